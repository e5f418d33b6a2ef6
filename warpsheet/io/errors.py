"""The errors of files that count as bad input (exit 2), apart from the modules that read
files, so that the command line can catch them without loading h5py."""


class RunFileError(ValueError):
    """A run file that is missing, unreadable or not a warpsheet run."""


class CheckpointError(ValueError):
    """A run file whose checkpoint is missing, unreadable or does not fit the run."""


class RunFileLocked(RunFileError):
    """Another process is writing this run file."""


class StorageError(RunFileError):
    """A commit that the file system refused (disk full, quota, file-size limit, I/O error);
    the file on disk is as it was at its last commit."""
