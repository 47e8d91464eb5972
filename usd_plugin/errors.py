"""The one error type users see.

Every user mistake (bad file, bad prim, bad attribute, impossible request) raises
:class:`MinwarpError` with a one-line message that names the file / prim / attribute.
The command line prints ``minwarp: <message>`` and exits with :data:`EXIT_USER_ERROR`;
it never shows a traceback for these.
"""

EXIT_USER_ERROR = 2


class MinwarpError(Exception):
    """A user-facing error; ``str(err)`` is one line naming what is wrong."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class SceneError(MinwarpError):
    """The USD stage cannot give what was asked (missing camera, no geometry, NaN points...)."""
