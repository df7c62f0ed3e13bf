"""MCAP recordings as rosbag2 writes and reads them (no ROS needed).

- :mod:`.schemas`  full ``ros2msg`` message definitions (rosbag2's concatenation rules)
- :mod:`.writer`   :class:`BagWriter`: profile ``ros2``, CDR messages, QoS/type-hash channel metadata
- :mod:`.reader`   :class:`BagReader`: log-time-ordered streaming of files and rosbag2 folders,
  damage-tolerant (:class:`RecordingError`), ground-truth metadata
- :mod:`.messages` plain-dict message builders and decoded-message -> numpy conversions
- :mod:`.cdr`      CDR encoding of plain-dict messages from their ``ros2msg`` schema text
- :mod:`.records`  damage-tolerant MCAP record framing, shared by the reader and :mod:`.journal`
"""

from .reader import (
    GROUND_TRUTH_METADATA,
    BagReader,
    RecordedMessage,
    RecordingError,
    TopicInfo,
    read_ground_truth,
    read_messages,
)
from .writer import BagWriter, QosProfile

__all__ = [
    "BagReader",
    "BagWriter",
    "GROUND_TRUTH_METADATA",
    "QosProfile",
    "RecordedMessage",
    "RecordingError",
    "TopicInfo",
    "read_ground_truth",
    "read_messages",
]
