"""ROS 2 MCAP input and output.

Reading (streaming, constant memory; MCAP files, rosbag2 directories in mcap or sqlite3
storage, ``.db3`` files): ``iter_frames(path, robot, ...)`` yields ``(Frame, FrameInfo)``
per master-clock tick (``jaxtrack.io.policy``; options in ``ReadOptions``); ``read_recording(path, ...)`` stacks a whole recording
into a host ``Recording`` (``.stacked()`` for ``Tracker.run`` / vmap). ``McapSource``
lists topics and streams raw messages; ``recover_mcap`` salvages an unfinished file.

Writing (atomic, interrupt-safe): ``write_recording`` / ``RecordingWriter`` (ROS 2 Image +
CameraInfo + JointState + TF + ground truth), ``TrackWriter`` (``/jaxtrack/tracks`` JSON and
a Foxglove ``foxglove.SceneUpdate``).

Errors: every user-caused failure raises a ``JaxtrackIOError`` subclass.
"""

from . import ros2  # noqa: F401
from .assemble import FrameInfo, FrameIterator, ReadOptions, ReadStats, iter_frames, read_recording  # noqa: F401
from .db3 import Db3Source, mcap_to_db3  # noqa: F401
from .errors import (  # noqa: F401
    JaxtrackIOError,
    JointMappingError,
    McapFormatError,
    MessageDecodeError,
    TopicError,
    TransformError,
)
from .policy import SourceStats  # noqa: F401
from .reader import McapSource, Source, TopicInfo, open_source, recover_mcap  # noqa: F401
from .writer import (  # noqa: F401
    CameraCalibration,
    RecordingEncoding,
    RecordingWriter,
    TrackFileOptions,
    TrackWriter,
    scene_update,
    sigterm_as_interrupt,
    tracks_message,
    write_recording,
)
