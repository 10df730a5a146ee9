"""Domain exceptions of the rosbag2 MCAP bag library."""
from __future__ import annotations

import errno as _errno


class BagError(ValueError):
    """A bag cannot be written or read as asked; the message names the path and the numbers."""


class BagExistsError(BagError):
    """The output bag directory (or one of its files) already exists; bags are never overwritten."""


class BagFormatError(BagError):
    """A bag file is missing, truncated or corrupt, or its metadata is inconsistent."""


class BagSchemaError(BagError):
    """A message type's definition (``.msg``) or type hash (``.json``) cannot be found or parsed."""


class BagTopicError(BagError):
    """A topic is unknown, registered twice with different types, or holds unexpected messages."""


class BagWriteError(BagError):
    """The operating system refused a write of the bag (disk full, quota, I/O error).

    ``errno`` is the ``OSError``'s code; :attr:`disk_full` tells a full disk or quota apart.
    """

    def __init__(self, message: str, errno: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno

    @property
    def disk_full(self) -> bool:
        """The write failed because the file system (or the user's quota) is full."""
        return self.errno in (_errno.ENOSPC, _errno.EDQUOT)


def write_error(path: object, exc: OSError) -> BagWriteError:
    """The :class:`BagWriteError` for ``exc`` raised writing ``path``: "no space left on device writing …"."""
    if exc.errno in (_errno.ENOSPC, _errno.EDQUOT):
        return BagWriteError(f"no space left on device writing {path}", exc.errno)
    return BagWriteError(f"cannot write {path}: {(exc.strerror or type(exc).__name__).lower()}", exc.errno)
