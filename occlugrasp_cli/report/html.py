"""A self-contained HTML page: escaped text, inlined images (data URIs), tables, notices, one stylesheet.

Nothing on the page is fetched: images are ``data:`` URIs, the stylesheet is inline, there is no
script, and the icon is empty, so the page reads the same offline, from a file or a phone. Text is
escaped unless it is :class:`Markup` (HTML this module made)::

    page = Page("kitchen", "session report")
    page.add(Section("fuse", "Map", [figure(png_path, "fused surface"), table(["a"], [[1]])]))
    html_text = page.render()
"""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "Markup",
    "Page",
    "Section",
    "bytes_text",
    "data_uri",
    "definition_list",
    "esc",
    "figure",
    "link",
    "notice",
    "number",
    "table",
]


class Markup(str):
    """A string that is already HTML: inserted as it is, never escaped again."""


def esc(value: Any) -> Markup:
    """``value`` as HTML: :class:`Markup` as it is, anything else as escaped text (None as a dash)."""
    if isinstance(value, Markup):
        return value
    if value is None:
        return Markup("–")
    return Markup(html.escape(str(value), quote=True))


def number(value: Any, digits: int = 3, unit: str = "") -> str:
    """A number for a person: ``digits`` significant digits, a thin space and ``unit``; a dash for None."""
    if value is None:
        return "–"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    text = f"{value:,}" if isinstance(value, int) else f"{value:.{digits}g}"
    return f"{text} {unit}" if unit else text


def bytes_text(n: int | None) -> str:
    """A size in B, KiB, MiB or GiB."""
    if n is None:
        return "–"
    size = float(n)
    for unit in ("B", "KiB", "MiB"):
        if size < 1024:
            return f"{n} B" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} GiB"


_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".svg": "image/svg+xml"}


def data_uri(data: bytes | str | Path, mime: str | None = None) -> str:
    """A ``data:`` URI of an image: the bytes, or the file at a path (its type from its suffix)."""
    if isinstance(data, (str, Path)):
        path = Path(data)
        mime = mime or _MIME.get(path.suffix.lower(), "application/octet-stream")
        data = path.read_bytes()
    return f"data:{mime or 'image/png'};base64," + base64.b64encode(data).decode("ascii")


def figure(image: bytes | Path, caption: str, *, alt: str | None = None, thumb: bool = False) -> Markup:
    """An inlined image with its caption. ``thumb`` makes it a small table-cell picture."""
    cls = "thumb" if thumb else "fig"
    src = data_uri(image)
    img = f'<img class="{cls}" src="{src}" alt="{esc(alt or caption)}" loading="eager">'
    if thumb:
        return Markup(img)
    return Markup(f"<figure>{img}<figcaption>{esc(caption)}</figcaption></figure>")


def link(target: Path | str, text: str | None = None, *, base: Path | None = None) -> Markup:
    """A link to a file: relative to ``base`` (the page's folder) when given, so a folder moved
    with its report keeps its links."""
    target = Path(target)
    href = os.path.relpath(target, base) if base is not None else str(target)
    href = Path(href).as_posix()
    return Markup(f'<a href="{esc(href)}">{esc(text if text is not None else target.name)}</a>')


def notice(kind: str, text: Any) -> Markup:
    """A highlighted statement: ``kind`` is ``missing``, ``stale``, ``ok`` or ``info``."""
    return Markup(f'<p class="notice {esc(kind)}">{esc(text)}</p>')


def table(
    headers: Sequence[Any], rows: Iterable[Sequence[Any]], *, cls: str = "", caption: str | None = None
) -> Markup:
    """A table that scrolls sideways on its own (not the page) when it is wider than the screen."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>" for row in rows)
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    return Markup(
        f'<div class="scroll"><table class="{esc(cls)}">{cap}<thead><tr>{head}</tr></thead>'
        f"<tbody>{body}</tbody></table></div>"
    )


def definition_list(items: Iterable[tuple[Any, Any]]) -> Markup:
    """Name–value pairs, two columns on a wide screen and stacked on a phone."""
    body = "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in items)
    return Markup(f'<dl class="facts">{body}</dl>')


@dataclass(frozen=True)
class Section:
    """One part of the page: an ``id`` (its anchor), a title, and its contents (HTML or text)."""

    id: str
    title: str
    body: Sequence[Any]
    state: str = ""

    def render(self) -> str:
        badge = f' <span class="badge {esc(self.state)}">{esc(self.state)}</span>' if self.state else ""
        inner = "\n".join(esc(b) if isinstance(b, Markup) else f"<p>{esc(b)}</p>" for b in self.body)
        return f'<section id="{esc(self.id)}"><h2>{esc(self.title)}{badge}</h2>\n{inner}\n</section>'


_CSS = """
:root { color-scheme: light; --fg: #1b1f24; --muted: #5b6470; --line: #d7dce2; --bg: #ffffff;
  --soft: #f3f5f8; --ok: #1a7f37; --stale: #9a6700; --missing: #cf222e; }
* { box-sizing: border-box; }
html { -webkit-text-size-adjust: 100%; }
body { margin: 0; font: 16px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif;
  color: var(--fg); background: var(--bg); }
header, main, footer { max-width: 1100px; margin: 0 auto; padding: 0 14px; }
header { padding-top: 14px; border-bottom: 1px solid var(--line); }
h1 { font-size: 1.45rem; margin: 0.2em 0; overflow-wrap: anywhere; }
h2 { font-size: 1.2rem; margin: 1.4em 0 0.5em; border-bottom: 1px solid var(--line); padding-bottom: 0.2em; }
h3 { font-size: 1.05rem; margin: 1.1em 0 0.4em; }
p, li, dd { overflow-wrap: anywhere; }
.sub { color: var(--muted); margin: 0 0 0.6em; }
nav { display: flex; flex-wrap: wrap; gap: 4px 12px; padding: 6px 0 10px; }
nav a { white-space: nowrap; }
a { color: #0860c4; }
figure { margin: 0.6em 0; }
img.fig { display: block; max-width: 100%; height: auto; border: 1px solid var(--line); }
img.thumb { display: block; width: 160px; max-width: 40vw; height: auto; }
figcaption { color: var(--muted); font-size: 0.9rem; }
.scroll { overflow-x: auto; -webkit-overflow-scrolling: touch; max-width: 100%; margin: 0.5em 0; }
table { border-collapse: collapse; font-size: 0.92rem; }
th, td { border: 1px solid var(--line); padding: 4px 7px; text-align: left; vertical-align: top; }
th { background: var(--soft); }
td .paper { display: block; color: var(--muted); font-size: 0.82rem; }
caption { text-align: left; color: var(--muted); padding: 2px 0; }
dl.facts { display: grid; grid-template-columns: minmax(9em, max-content) 1fr; gap: 3px 14px; margin: 0.5em 0; }
dl.facts dt { color: var(--muted); }
dl.facts dd { margin: 0; }
.notice { padding: 8px 10px; border-left: 4px solid var(--line); background: var(--soft); }
.notice.missing { border-color: var(--missing); }
.notice.stale { border-color: var(--stale); }
.notice.ok { border-color: var(--ok); }
.badge { font-size: 0.75rem; font-weight: 600; padding: 1px 6px; border-radius: 8px; vertical-align: middle;
  background: var(--soft); border: 1px solid var(--line); }
.badge.missing { color: var(--missing); } .badge.stale { color: var(--stale); }
.badge.up-to-date, .badge.ok { color: var(--ok); }
footer { color: var(--muted); font-size: 0.85rem; padding: 16px 14px 30px; }
@media (max-width: 600px) {
  body { font-size: 15px; }
  dl.facts { grid-template-columns: 1fr; }
  dl.facts dd { margin-bottom: 4px; }
}
"""


@dataclass
class Page:
    """The page being built: a title, a line under it, sections in order, and a footer line."""

    title: str
    subtitle: str = ""
    sections: list[Section] = field(default_factory=list)
    footer: str = ""

    def add(self, section: Section) -> None:
        self.sections.append(section)

    def render(self) -> str:
        """The whole document as one string."""
        nav = "".join(f'<a href="#{esc(s.id)}">{esc(s.title)}</a>' for s in self.sections)
        body = "\n".join(s.render() for s in self.sections)
        return (
            "<!DOCTYPE html>\n"
            '<html lang="en"><head><meta charset="utf-8">\n'
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            '<link rel="icon" href="data:,">\n'
            f"<title>{esc(self.title)}</title>\n<style>{_CSS}</style></head>\n"
            f"<body><header><h1>{esc(self.title)}</h1>"
            f'<p class="sub">{esc(self.subtitle)}</p><nav>{nav}</nav></header>\n'
            f"<main>\n{body}\n</main>\n<footer>{esc(self.footer)}</footer></body></html>\n"
        )
