"""CDR (de)serialization of ROS 2 messages from the ``ros2msg`` definitions a recording carries.

Decoding uses ``mcap_ros2``'s public :class:`~mcap_ros2.decoder.DecoderFactory`. Encoding uses its
private ``_dynamic.serialize_dynamic``: the public ``mcap_ros2.writer.Writer`` registers channels
without metadata, and a rosbag2 channel needs its ``offered_qos_profiles`` (mcap-ros2-support
0.6.0). That private import, and so pyproject's ``<0.7`` pin, is this module's alone.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from typing import Any

from mcap.records import Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

__all__ = ["Decoder", "Encoder", "decoder", "encoder"]

Decoder = Callable[[bytes], Any]
"""CDR bytes → the decoded message (attributes named as the message's fields)."""

Encoder = Callable[[Any], bytes]
"""A message as a dict of its fields → CDR bytes."""


def decoder(type_name: str, text: str) -> Decoder:
    """The decoder of ``type_name`` defined by ``text``; raises on a malformed definition."""
    schema = Schema(id=1, name=type_name, encoding=SchemaEncoding.ROS2, data=text.encode())
    # The message parser prints its complaints to stderr before raising; callers say it in one line.
    with contextlib.redirect_stderr(io.StringIO()):
        decode = DecoderFactory().decoder_for(MessageEncoding.CDR, schema)
    if decode is None:  # only for another encoding, which the schema above is not
        raise ValueError(f"no CDR decoder for {type_name}")
    return decode


def encoder(type_name: str, text: str) -> Encoder:
    """The encoder of ``type_name`` defined by ``text``."""
    return serialize_dynamic(type_name, text)[type_name]
