"""Reading a viz MCAP back with the mcap reader (protobuf decoded from the file's own schemas)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from occlugrasp_cli.transforms import quat_xyzw_to_matrix


def read_viz(path: Path) -> tuple[dict[str, tuple[str, str]], list[tuple[str, int, Any]]]:
    """({topic: (schema name, schema encoding)}, [(topic, log time [ns], decoded message)])."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        channels = {
            c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding)
            for c in summary.channels.values()
        }
        messages = [(ch.topic, msg.log_time, dec) for _, ch, msg, dec in reader.iter_decoded_messages()]
    return channels, messages


def sphere_covariance(sphere: Any) -> tuple[np.ndarray, np.ndarray]:
    """(covariance, mean) an ellipsoid stands for when its semi-axes are 2σ: R diag((size/4)²) Rᵀ."""
    q = sphere.pose.orientation
    R = quat_xyzw_to_matrix([q.x, q.y, q.z, q.w])
    sigma = np.array([sphere.size.x, sphere.size.y, sphere.size.z]) / 4.0
    p = sphere.pose.position
    return R @ np.diag(sigma**2) @ R.T, np.array([p.x, p.y, p.z])
