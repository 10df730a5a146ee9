"""rosbag2 (Jazzy) compatible MCAP bags without rosbag2: writer, reader, reindex.

The bags are directories holding ``metadata.yaml`` (version 9) and ``<dir>_<k>.mcap`` files, exactly
as ``ros2 bag record -s mcap`` writes them, so ``ros2 bag info/play``, Foxglove, PlotJuggler and
``rosbags`` open them unchanged. Messages are handled as CDR bytes; no module here needs rclpy
(the reader imports ``rclpy.serialization`` lazily, only to deserialise when asked).
"""
from __future__ import annotations

from gpc_msgs_py.bag.errors import (
    BagError, BagExistsError, BagFormatError, BagSchemaError, BagTopicError, BagWriteError,
)
from gpc_msgs_py.bag.qos import make_qos_dict, qos_from_dict, qos_to_dict
from gpc_msgs_py.bag.reader import BagReader, JointStateArrays, TopicInfo
from gpc_msgs_py.bag.reindex import reindex
from gpc_msgs_py.bag.writer import BagWriter

__all__ = [
    "BagError", "BagExistsError", "BagFormatError", "BagSchemaError", "BagTopicError", "BagWriteError",
    "BagReader", "BagWriter", "JointStateArrays", "TopicInfo",
    "make_qos_dict", "qos_from_dict", "qos_to_dict", "reindex",
]
