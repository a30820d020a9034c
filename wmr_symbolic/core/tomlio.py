"""The one TOML reader of the toolkit: parameter files, scenario files and sweep specifications."""

from __future__ import annotations

import tomllib
from pathlib import Path

from wmr_symbolic.core.errors import ConfigError

__all__ = ["load_toml"]


def load_toml(path, what: str) -> dict:
    """Read a TOML file into a dict.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    what : str
        What the file is (``"parameter file"``, ``"sweep spec"``), used in error messages.

    Raises
    ------
    ConfigError
        If the file does not exist, is a folder, cannot be read or is not valid TOML.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(p)!r}: expected an existing file, found none") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {str(p)!r}: expected a file, found a folder") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {str(p)!r}: expected valid TOML, found error: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{what} {str(p)!r}: cannot be read ({exc.strerror})") from None
