"""Input and output: any bag in, typed messages and numpy arrays out; MCAP or bag files written.

- :func:`open_bag` (:mod:`.reader`) opens every supported format by what the path is, through
  its registry of readers (:data:`.reader.READERS`); the types they share (:class:`Bag`,
  :class:`BagInfo`, :class:`Message`, ReadStats, ResumePoint, the errors) are in :mod:`.base`;
- :meth:`Bag.messages` reads a time window (``start_ns``, ``end_ns``: a segment worker's share,
  the slice of the whole read) and gives each message's record (``Message.raw``) with it;
- :mod:`.pointcloud2` reads a PointCloud2 straight from its record (``data`` a view of it);
- :mod:`.messages` converts PointCloud2 and LaserScan messages to :class:`Cloud` and :class:`Scan`;
- :mod:`.velodyne` decodes raw VLP-16 packets;
- :func:`open_writer` writes MCAP (the output contract), ROS 1 bags, rosbag2 folders or bare
  .db3 files; every output file of every command goes through :mod:`.outputs` (atomic, never
  over an input or anything but a regular file, one writer at a time);
- :mod:`.results` reads back what was written: the run's metadata, and where a damaged
  result ends.
"""

from scanfusion_cli.io.base import Bag, BagInfo, Message, ReaderError, TopicError, TopicInfo
from scanfusion_cli.io.messages import MessageError, cloud_from_msg, scan_from_msg, scan_to_msg
from scanfusion_cli.io.reader import open_bag
from scanfusion_cli.io.typestore import ros1_store, ros2_store
from scanfusion_cli.io.velodyne import PacketError, decode_scan_msg, read_packet_file
from scanfusion_cli.io.writer import BagWriter, WriterError, open_writer

__all__ = [
    "Bag", "BagInfo", "BagWriter", "Message", "MessageError", "PacketError", "ReaderError",
    "TopicError", "TopicInfo", "WriterError", "cloud_from_msg", "decode_scan_msg", "open_bag",
    "open_writer", "read_packet_file", "ros1_store", "ros2_store", "scan_from_msg",
    "scan_to_msg",
]
