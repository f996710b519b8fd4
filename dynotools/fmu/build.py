"""Build the DriverVehicle FMU (FMI 2.0 or FMI 3.0 Co-Simulation) from its C sources with gcc.

The sources are ``fmus/DriverVehicle/`` (:func:`dynotools.resources.fmu_source_dir`); the FMI
headers are the ones FMPy ships (``fmpy/c-code``). One C model (model.c, physics.c) and what both FMI
interfaces share (cosimulation.c: initialization, variable checks, FMU state) are compiled with
``fmi2Functions.c`` for FMI 2.0 or with ``fmi3Functions.c`` for FMI 3.0: every ``*.c`` of the folder but
the other version's interface file (:func:`interface_sources`). The variables are written
once, in the FMI 2.0 ``modelDescription.xml``; the FMI 3.0 model description and the documentation
page are rendered from it (:mod:`dynotools.fmu.description`). The ``.fmu`` holds::

    modelDescription.xml
    binaries/linux64/DriverVehicle.so            (FMI 3.0: binaries/x86_64-linux/)
    sources/model.c  sources/cosimulation.c  sources/fmi2Functions.c ...   (every *.c and *.h built;
                                          FMI 3.0: fmi3Functions.c and sources/buildDescription.xml)
    documentation/index.html  documentation/README.md
    documentation/ece15_input.csv  documentation/ece15_result.csv   (the reference result)

:func:`default_fmu` keeps one build per FMI version and source hash in the user cache
(``$XDG_CACHE_HOME/dynotools/fmu/`` or ``~/.cache/dynotools/fmu/``): a change to any source file
makes a new build; two processes building at once each write a temporary file and rename it into
place, so a reader never sees half an FMU.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from ..errors import FmuError
from ..fileio import atomic_path
from ..resources import fmu_source_dir
from . import description

MODEL_IDENTIFIER = "DriverVehicle"
#: compiler flags; part of the cache key
CFLAGS = ("-shared", "-fPIC", "-O2", "-fvisibility=default", "-std=c99", "-Wall", "-Wextra")
#: bump when the packaging below changes, so cached builds are redone
BUILD_LAYOUT_VERSION = "2"
SOURCE_SUFFIXES = (".c", ".h")
#: the FMI versions the model builds as, and the interface file of each
FMI_VERSIONS = ("2", "3")
INTERFACE_SOURCES = {"2": "fmi2Functions.c", "3": "fmi3Functions.c"}
#: the reference result shipped with the model (``reference/``) and what each file is
REFERENCE_FILES = {
    "ece15_input.csv": "inputs of the reference run: ECE 15 at a 0.5 s communication step "
                       "(v_ref, a_ref, a_ff as `dynotools simulate` sends them; every other variable at its start value)",
    "ece15_result.csv": "outputs of the reference run at the communication points",
}


def check_fmi_version(fmi_version) -> str:
    """``"2"`` or ``"3"`` (also accepts 2, 3, ``"2.0"``, ``"3.0"``); anything else is an :class:`FmuError`."""
    text = str(fmi_version).strip()
    text = {"2.0": "2", "3.0": "3"}.get(text, text)
    if text not in FMI_VERSIONS:
        raise FmuError(f"FMI version {fmi_version!r}: the {MODEL_IDENTIFIER} FMU builds as FMI "
                       f"{' or '.join(FMI_VERSIONS)}")
    return text


def fmi_headers_dir(fmi_version="2") -> Path:
    """Folder with the FMI headers (``fmi2Functions.h``, ``fmi3Functions.h`` ...) that FMPy ships."""
    import fmpy

    version = check_fmi_version(fmi_version)
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / f"fmi{version}Functions.h").is_file():
        raise FmuError(f"FMI {version}.0 headers not found in {path} (is fmpy installed completely?)")
    return path


def platform_tag(fmi_version="2") -> str:
    """FMI platform folder name of this machine as FMPy names it: ``linux64`` (FMI 2.0) or
    ``x86_64-linux`` (FMI 3.0 platform tuple)."""
    import fmpy

    return fmpy.platform if check_fmi_version(fmi_version) == "2" else fmpy.platform_tuple


def _shared_library_suffix() -> str:
    import fmpy

    return fmpy.sharedLibraryExtension


def source_files(source_dir=None) -> list[Path]:
    """The C sources and headers of the model, sorted by name."""
    source_dir = Path(source_dir) if source_dir is not None else fmu_source_dir(MODEL_IDENTIFIER)
    files = sorted(p for p in source_dir.iterdir() if p.suffix in SOURCE_SUFFIXES and p.is_file())
    if not files or not (source_dir / "modelDescription.xml").is_file():
        raise FmuError(f"{source_dir}: no FMU sources here (expected *.c, *.h and modelDescription.xml)")
    return files


def interface_sources(source_dir, fmi_version="2") -> list[Path]:
    """The files of one FMI version's build: every source but the other versions' interface files."""
    version = check_fmi_version(fmi_version)
    others = {name for v, name in INTERFACE_SOURCES.items() if v != version}
    files = [p for p in source_files(source_dir) if p.name not in others]
    if INTERFACE_SOURCES[version] not in {p.name for p in files}:
        raise FmuError(f"{source_dir}: no {INTERFACE_SOURCES[version]}, cannot build the FMI {version}.0 FMU")
    return files


def reference_files(source_dir=None) -> list[Path]:
    """The reference result files in ``reference/`` that exist (see :data:`REFERENCE_FILES`)."""
    source_dir = Path(source_dir) if source_dir is not None else fmu_source_dir(MODEL_IDENTIFIER)
    return [source_dir / "reference" / name for name in REFERENCE_FILES
            if (source_dir / "reference" / name).is_file()]


def source_hash(source_dir=None, fmi_version="2") -> str:
    """SHA-256 over everything that goes into the FMU: the FMI version, sources, modelDescription.xml,
    README.md, the reference result, the renderings' code, compiler flags and the build layout (hex)."""
    source_dir = Path(source_dir) if source_dir is not None else fmu_source_dir(MODEL_IDENTIFIER)
    version = check_fmi_version(fmi_version)
    digest = hashlib.sha256()
    digest.update(f"layout {BUILD_LAYOUT_VERSION}\nfmi {version}\nflags {' '.join(CFLAGS)}\n".encode())
    extra = [p for p in (source_dir / "modelDescription.xml", source_dir / "README.md") if p.is_file()]
    extra += [*reference_files(source_dir), Path(description.__file__)]
    for path in [*source_files(source_dir), *extra]:
        digest.update(path.name.encode() + b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


def cache_dir() -> Path:
    """Where built FMUs are kept: ``$XDG_CACHE_HOME/dynotools/fmu`` or ``~/.cache/dynotools/fmu``."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "dynotools" / "fmu"


def _compiler() -> str:
    compiler = os.environ.get("CC") or "gcc"
    path = shutil.which(compiler)
    if path is None:
        raise FmuError(f"cannot build the {MODEL_IDENTIFIER} FMU: C compiler '{compiler}' not found on PATH "
                       "(install gcc, e.g. apt-get install gcc, or set CC)")
    return path


def _first_error_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in lines:
        if "error" in line.lower():
            return line
    return lines[0] if lines else "no compiler output"


def compile_library(source_dir, library_path, fmi_version="2") -> None:
    """Compile the model with one FMI version's interface into a shared library with gcc
    (``-fvisibility=default``: every FMI function is exported). A missing compiler or a compile error
    is an :class:`FmuError` with one line."""
    source_dir = Path(source_dir)
    sources = [str(p) for p in interface_sources(source_dir, fmi_version) if p.suffix == ".c"]
    command = [_compiler(), *CFLAGS, f"-I{fmi_headers_dir(fmi_version)}", f"-I{source_dir}", "-o",
               str(library_path), *sources, "-lm"]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise FmuError(f"cannot build the {MODEL_IDENTIFIER} FMU: running {command[0]} failed: {err}") from None
    if done.returncode != 0:
        raise FmuError(f"cannot build the {MODEL_IDENTIFIER} FMU from {source_dir}: "
                       f"{_first_error_line(done.stderr or done.stdout)}")


def fmu_members(source_dir, fmi_version="2") -> dict[str, bytes]:
    """Everything of the ``.fmu`` but the binary: archive name -> content."""
    source_dir = Path(source_dir)
    version = check_fmi_version(fmi_version)
    desc = description.read_description(source_dir / "modelDescription.xml")
    files = interface_sources(source_dir, version)
    members = {}
    if version == "2":
        members["modelDescription.xml"] = (source_dir / "modelDescription.xml").read_bytes()
    else:
        members["modelDescription.xml"] = description.fmi3_model_description(desc)
        members["sources/buildDescription.xml"] = description.fmi3_build_description(
            MODEL_IDENTIFIER, [p.name for p in files if p.suffix == ".c"])
    for path in files:
        members[f"sources/{path.name}"] = path.read_bytes()
    readme_path = source_dir / "README.md"
    readme = readme_path.read_text(encoding="utf-8") if readme_path.is_file() else ""
    if readme:
        members["documentation/README.md"] = readme.encode("utf-8")
    links = [("README.md", "the model's README")] if readme else []
    for path in reference_files(source_dir):
        members[f"documentation/{path.name}"] = path.read_bytes()
        links.append((path.name, REFERENCE_FILES[path.name]))
    members["documentation/index.html"] = description.documentation_html(
        desc, readme, files=links, fmi_version=version).encode("utf-8")
    return members


def build_fmu(out_path=None, source_dir=None, fmi_version="2") -> Path:
    """Compile the DriverVehicle sources and zip them into an ``.fmu``; returns its path.

    ``fmi_version``: ``"2"`` (FMI 2.0, the default) or ``"3"`` (FMI 3.0), both Co-Simulation.
    ``out_path`` defaults to the cache file of the current sources (see :func:`default_fmu`).
    ``source_dir`` defaults to the shipped ``fmus/DriverVehicle``. The file is written atomically.
    """
    version = check_fmi_version(fmi_version)
    source_dir = Path(source_dir) if source_dir is not None else fmu_source_dir(MODEL_IDENTIFIER)
    out_path = Path(out_path) if out_path is not None else cached_fmu_path(source_dir, version)
    members = fmu_members(source_dir, version)
    with tempfile.TemporaryDirectory(prefix="dynotools-fmu-") as tmp:
        library = Path(tmp) / f"{MODEL_IDENTIFIER}{_shared_library_suffix()}"
        compile_library(source_dir, library, version)
        with atomic_path(out_path) as tmp_fmu:
            with zipfile.ZipFile(tmp_fmu, "w", compression=zipfile.ZIP_DEFLATED) as archive:
                archive.writestr("modelDescription.xml", members.pop("modelDescription.xml"))
                archive.write(library, f"binaries/{platform_tag(version)}/{library.name}")
                for name, content in members.items():
                    archive.writestr(name, content)
    return out_path


def cached_fmu_path(source_dir=None, fmi_version="2") -> Path:
    """Path of the cached build of the current sources as one FMI version (it may not exist yet)."""
    version = check_fmi_version(fmi_version)
    return cache_dir() / f"{MODEL_IDENTIFIER}-fmi{version}-{source_hash(source_dir, version)[:16]}.fmu"


def default_fmu(fmi_version="2") -> Path:
    """The DriverVehicle FMU of the current sources: built into the cache on first use, then reused."""
    path = cached_fmu_path(fmi_version=fmi_version)
    if path.is_file():
        return path
    return build_fmu(path, fmi_version=fmi_version)
