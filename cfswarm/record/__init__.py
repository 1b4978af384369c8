"""The flight recorder: MCAP files written, read back and recovered.

``writer`` holds :class:`Recorder` (a thread of its own; producers never block), ``reader``
:func:`open_recording` (one clear error for every file that is not a finished cfswarm recording),
``recover`` the rewrite of a truncated file, ``messages`` and ``schemas`` the channel formats,
``meta`` the versions, start metadata and default file name.
"""

from cfswarm.record.errors import RecordingError
from cfswarm.record.messages import Event, Level, TrackingRecord
from cfswarm.record.meta import default_recording_path
from cfswarm.record.reader import Attachment, ChannelInfo, Recording, Stamped, open_recording
from cfswarm.record.recover import RecoverCounts, recover
from cfswarm.record.writer import Recorder, RecorderStats

__all__ = [
    "Attachment",
    "ChannelInfo",
    "Event",
    "Level",
    "Recorder",
    "RecorderStats",
    "Recording",
    "RecordingError",
    "RecoverCounts",
    "Stamped",
    "TrackingRecord",
    "default_recording_path",
    "open_recording",
    "recover",
]
