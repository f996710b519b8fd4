"""Where the shipped data lives: cycles, segments, procedures, DBC, FMU sources, vehicles.

Installed, they are data packages inside ``dynotools/data/``; in a source checkout (editable install
or running from the tree) they are the top-level folders ``cycles/``, ``dbc/`` and ``fmus/``.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
_SOURCE_ROOT = _PACKAGE_DIR.parent


def _data_dir(installed: str, in_tree: str) -> Path:
    candidate = _PACKAGE_DIR / "data" / installed
    if candidate.is_dir():
        return candidate
    return _SOURCE_ROOT / in_tree


def cycles_dir() -> Path:
    """Folder of the built-in cycle CSVs (and PROVENANCE.md)."""
    return _data_dir("cycles", "cycles")


def segments_dir() -> Path:
    """Folder of the shipped speed segments (for ``transform --insert``)."""
    return cycles_dir() / "segments"


def procedures_dir() -> Path:
    """Folder of the shipped procedure files (TOML: cycles and soaks in order)."""
    return cycles_dir() / "procedures"


def dbc_dir() -> Path:
    """Folder of the shipped DBC files."""
    return _data_dir("dbc", "dbc")


def default_dbc_path() -> Path:
    """The setpoint/feedback protocol, ``dynotools.dbc``."""
    return dbc_dir() / "dynotools.dbc"


def fmu_source_dir(model: str = "DriverVehicle") -> Path:
    """Folder with the C sources and modelDescription.xml of a shipped FMU."""
    return _data_dir(f"fmus/{model}", f"fmus/{model}")


def vehicles_dir() -> Path:
    """Folder of the built-in vehicle TOML files."""
    return _PACKAGE_DIR / "vehicles"


def shipped_names(folder: Path, suffix: str = ".toml") -> list[str]:
    """Names (file stems) of the shipped files of ``folder`` with ``suffix``, sorted."""
    return sorted(p.stem for p in folder.glob(f"*{suffix}"))


def named_file(spec, folder: Path, what: str, suffix: str = ".toml") -> Path:
    """The file ``spec`` names: a path that exists, else the shipped ``folder/SPEC{suffix}`` for a bare
    name. Anything else is an InputError that lists the shipped names (``what``: "built-in vehicle", ...)."""
    from .errors import InputError

    text_spec = str(spec)
    path = Path(text_spec)
    if path.exists():
        return path
    shipped = folder / f"{text_spec}{suffix}"
    if path.suffix == "" and shipped.is_file():
        return shipped
    names = shipped_names(folder, suffix)
    kind = what.split()[0]   # "built-in" or "shipped"
    raise InputError(f"{text_spec}: no such file and not a {what} ({kind}: {', '.join(names)})")


def is_procedure_spec(spec) -> bool:
    """Whether ``spec`` names a test procedure: a ``.toml`` path, or a shipped procedure's name."""
    path = Path(str(spec))
    if path.suffix.lower() == ".toml":
        return True
    return path.suffix == "" and not path.exists() and (procedures_dir() / f"{path}.toml").is_file()
