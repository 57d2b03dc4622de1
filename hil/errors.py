"""The project's small error tree. Setup code raises these; hot loops count, never raise."""


class HilError(Exception):
    """A user-facing problem: the CLI prints its message on one line and exits non-zero."""


class ScenarioError(HilError, ValueError):
    """A scenario or filter file that cannot be used, naming the file and the field."""


class DbcError(HilError):
    """The DBC does not implement the layout this project relies on."""


class ProfileError(HilError, ValueError):
    """A bus profile (or the database or EDS it names) that cannot be used, naming the file,
    the key and the value."""


class BusError(HilError):
    """A CAN bus that cannot be opened or used."""


def write_error(path: object, exc: OSError) -> HilError:
    """An OSError of writing ``path`` (a full disk, a vanished folder) as one line naming the
    file: the OSError of a write, unlike an open's, carries no file name."""
    return HilError(f"{path}: {exc.strerror or exc}")
