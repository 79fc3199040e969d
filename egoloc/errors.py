"""Error types. An InputError is the user's problem (bad file, bad option): the CLI prints its
one-line message and exits with status 2, never a traceback."""
from __future__ import annotations


class EgoLocError(Exception):
    """Base class of EgoLoc's own errors."""


class InputError(EgoLocError):
    """Bad input: a missing, unreadable or inconsistent file, or a nonsense option.

    The message is one line and names the file (or option) and the problem; a file name that is
    not valid UTF-8 is escaped (`displayable`), so the message can always be printed and saved."""

    def __init__(self, message: str):
        super().__init__(displayable(" ".join(str(message).split())))


class ConfigError(InputError):
    """A config field with a bad value. The message names the field (`trials must be ...`), as
    the Python API knows it; the command line names the flag that sets it instead (`field`,
    `problem`: egoloc.commands._config)."""

    def __init__(self, field: str, problem: str):
        self.field, self.problem = field, problem
        super().__init__(f"{field} {problem}")


def displayable(text: str) -> str:
    """`text` as valid Unicode (docs/inputs.md, "File names that are not UTF-8"): a byte of a file
    name that is not UTF-8 (Python holds it as a lone surrogate, U+DC80..U+DCFF) becomes `\\xNN`,
    any other lone surrogate `\\uNNNN`. Text that is already valid comes back unchanged."""
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        pass
    return "".join(f"\\x{ord(ch) - 0xDC00:02x}" if 0xDC80 <= ord(ch) <= 0xDCFF else
                   f"\\u{ord(ch):04x}" if 0xD800 <= ord(ch) <= 0xDFFF else ch for ch in text)


class VLMError(EgoLocError):
    """A VLM call failed after its bounded retries (recorded as a failure, never a crash)."""


class MissingDependency(InputError):
    """An optional (or broken) part of the installation is missing; the message names the command
    that installs it. Raised before work starts where possible, and never recorded as a clip's own
    failure: it would fail every clip of a batch the same way."""


#: top-level module -> (what needs it, how to install it). One home for every install hint.
INSTALL_HINTS: dict[str, tuple[str, str]] = {
    "mediapipe": ("hand detection (MediaPipe Hands)",
                  "pip install mediapipe==0.10.21 (a core dependency: reinstall egoloc with `pip install egoloc`)"),
    "open3d": ("Open3D (synthetic clips: synth, demo, bench; --registration open3d)", "pip install 'egoloc[synth]'"),
    "libusb_package": ("Open3D (synthetic clips: synth, demo, bench; --registration open3d)",
                       "pip install 'egoloc[synth]'"),
    "torch": ("torch (hf: models, grounded-sam, --depth-model)", "pip install 'egoloc[hf]'"),
    "transformers": ("transformers (hf: models, grounded-sam, --depth-model)", "pip install 'egoloc[hf]'"),
    "ray": ("Ray (--executor ray)", "pip install 'egoloc[ray]'"),
    "tqdm": ("the progress bar", "pip install tqdm"),
    "yaml": ("reading YAML", "pip install pyyaml"),
}


def is_missing_package(e: BaseException) -> bool:
    """An ImportError that says a package (or OpenCV's libGL) is missing, not an EgoLoc bug
    such as a wrong import inside egoloc itself."""
    if not isinstance(e, ImportError):
        return False
    if "libGL.so" in str(e):
        return True
    name = (getattr(e, "name", None) or "").split(".")[0]
    return isinstance(e, ModuleNotFoundError) and bool(name) and name != "egoloc"


def missing_dependency(e: ImportError, what: str | None = None) -> MissingDependency:
    """The one-line error for an ImportError: which part needs the module and how to install it.
    A native library that failed to load (OpenCV's libGL.so.1 on a bare server) gets its own hint."""
    name = (getattr(e, "name", None) or "").split(".")[0]
    msg = str(e)
    if "libGL.so" in msg:
        return MissingDependency(f"OpenCV cannot load libGL.so.1 ({msg}): install the system library "
                                 "(Debian/Ubuntu: apt-get install libgl1), see docs/install.md")
    hint = INSTALL_HINTS.get(name)
    if hint is None:
        lead = f"{what} needs the Python package '{name or msg}'" if what else f"the Python package '{name or msg}'"
        return MissingDependency(f"{lead} is not installed: reinstall egoloc (pip install egoloc), "
                                 "see docs/install.md")
    need, how = hint
    return MissingDependency(f"{what or need} needs the Python package '{name}', which is not installed: {how}")


class Interrupted(KeyboardInterrupt):
    """A signal (SIGTERM from timeout, systemd or Kubernetes; SIGINT) asked the run to stop.
    A KeyboardInterrupt, so every path that handles Ctrl-C handles it; the exit status is
    128 + the signal's number (143 for SIGTERM, 130 for SIGINT)."""

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = int(signum)
