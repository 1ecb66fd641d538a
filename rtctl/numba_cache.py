"""Where Numba caches rtctl's kernels, and a broken cache made a cache miss instead of a crash.

Policy, settled when numba is first imported (before any ``@njit(cache=True)`` decorates):
NUMBA_CACHE_DIR if it is a writable directory (the systemd unit sets ``%C/rtctl/numba``); else
Numba's own places (``__pycache__`` beside the sources, ``$XDG_CACHE_HOME/numba`` or
``~/.cache/numba``) if writable; else a private ``~/.cache/rtctl/numba`` or
``${TMPDIR:-/tmp}/rtctl-numba-<uid>``, made 0700 and used only if it is ours, not a symlink and
not writable by others (numba loads its pickles as code); else no cache: every start compiles.
A cache file that cannot be read (empty, truncated, garbage: a power cut, a full disk) is a
miss: the kernel is compiled and the file rewritten; one that cannot be written leaves that
kernel uncached.  Each kind of trouble (and a NUMBA_CACHE_DIR that is not writable) is one
``rtctl: warning:`` line on stderr per process, never an exception.  Nothing here imports
numba, so that ``rtctl --version`` stays fast.
"""
from __future__ import annotations

import importlib.util
import os
import stat
import sys

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
_warned: set[str] = set()


class Choice:
    """What numba is to be told: ``cache_dir`` for NUMBA_CACHE_DIR ("" leaves it unset: numba's own
    locations), ``enabled`` False to compile without any cache, ``warning`` one line or "".
    (A plain class, not a dataclass: this module is imported by ``rtctl --version`` too.)"""

    __slots__ = ("cache_dir", "enabled", "warning")

    def __init__(self, cache_dir: str, enabled: bool, warning: str = ""):
        self.cache_dir, self.enabled, self.warning = cache_dir, enabled, warning

    def __repr__(self) -> str:
        return f"Choice({self.cache_dir!r}, {self.enabled!r}, {self.warning!r})"


# -- the location ---------------------------------------------------------------------------------

def _writable(path: str) -> str:
    """"" if ``path`` is (or could be made) a directory a file can be written in, else why not.
    The same test as numba's ``_CacheLocator.ensure_cache_path``: create it, write a file."""
    import tempfile  # here: tempfile alone costs rtctl --version a third of its import time
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        return exc.strerror or str(exc)
    return ""


def _creatable(path: str) -> bool:
    """True if ``path`` is a writable directory or could be created as one; creates nothing."""
    path = os.path.abspath(path)
    while not os.path.lexists(path):
        parent = os.path.dirname(path)
        if parent == path:
            return False
        path = parent
    return os.path.isdir(path) and os.access(path, os.W_OK | os.X_OK)


def numba_user_cache_dir() -> str:
    """The directory of numba's ``UserWideCacheLocator`` (numba.misc.appdirs' user_cache_dir
    "numba"), computed here because importing numba takes half a second."""
    if sys.platform == "darwin":
        return os.path.join(os.path.expanduser("~/Library/Caches"), "numba")
    return os.path.join(os.getenv("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "numba")


def package_dirs() -> list[str]:
    """Every source folder of rtctl and its drivers (each has a kernel's ``__pycache__``)."""
    tops = [_PACKAGE_DIR]
    try:   # drivers/ installs as rtctl.drivers: inside the package, or beside it when editable
        tops += importlib.util.find_spec("rtctl.drivers").submodule_search_locations or []
    except (ImportError, AttributeError, ValueError):
        pass
    found = []
    for top in dict.fromkeys(os.path.abspath(t) for t in tops):
        for root, dirs, files in os.walk(top):
            dirs[:] = [d for d in dirs if d != "__pycache__" and not d.startswith(".")]
            if any(f.endswith(".py") for f in files) and root not in found:
                found.append(root)
    return found


def _numba_defaults_work(dirs: list[str]) -> bool:
    """True if numba's own locators find a writable place for every kernel of ``dirs``."""
    if _creatable(numba_user_cache_dir()):
        return True
    return bool(dirs) and all(_creatable(os.path.join(d, "__pycache__")) for d in dirs)


def _private_problem(path: str) -> str:
    """"" if ``path`` is now a directory of ours alone (created 0700 if missing), else why not."""
    try:
        os.makedirs(os.path.dirname(path), mode=0o700, exist_ok=True)
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            pass
        st = os.lstat(path)
    except OSError as exc:
        return exc.strerror or str(exc)
    if stat.S_ISLNK(st.st_mode):
        return "a symlink"
    if not stat.S_ISDIR(st.st_mode):
        return "not a directory"
    if st.st_uid != os.geteuid():
        return f"owned by uid {st.st_uid}"
    if st.st_mode & 0o022:
        return f"writable by others (mode {stat.S_IMODE(st.st_mode):o})"
    return _writable(path)


def private_dirs() -> list[str]:
    """Where a private cache may go, in order: under the user's cache directory, then the temp one."""
    base = os.getenv("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    tmp = os.getenv("TMPDIR") or "/tmp"
    return [os.path.join(base, "rtctl", "numba"), os.path.join(tmp, f"rtctl-numba-{os.geteuid()}")]


def choose(dirs: list[str] | None = None) -> Choice:
    """Pick the cache location by the policy of this module's docstring, from the environment.

    ``dirs`` are the source folders whose ``__pycache__`` numba may use (default: rtctl's).
    Creates at most the chosen directory; never raises.
    """
    given = os.getenv("NUMBA_CACHE_DIR", "")
    why = ""
    if given:
        problem = _writable(given)
        if not problem:
            return Choice(given, True)
        why = f"NUMBA_CACHE_DIR={given} is not a writable directory ({problem})"
    if _numba_defaults_work(package_dirs() if dirs is None else dirs):
        return Choice("", True, why and f"{why}: Numba's default cache locations are used instead")
    refused = []
    for path in private_dirs():
        problem = _private_problem(path)
        if not problem:
            return Choice(path, True, why and f"{why}: caching kernels in {path} instead")
        refused.append(f"{path}: {problem}")
    head = why or "no writable location for Numba's cache"
    return Choice("", False, f"{head} (nor {'; '.join(refused)}): every start compiles every kernel, uncached")


# -- numba's cache made forgiving ------------------------------------------------------------------

def warn_once(kind: str, message: str) -> None:
    """One line ``rtctl: warning: message`` on stderr, the first time only for each ``kind``."""
    if kind in _warned:
        return
    _warned.add(kind)
    print(f"rtctl: warning: {' '.join(message.split())[:400]}", file=sys.stderr, flush=True)


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _damaged(path: str, exc: BaseException) -> None:
    warn_once("damaged", f"Numba cache file {path} is damaged or unreadable ({_why(exc)}): the kernel is "
                         f"compiled afresh and the file rewritten (other damaged cache files are not reported)")


# numba (0.68) lets any error reading its cache escape: an empty or garbled index raises EOFError or
# UnpicklingError from IndexDataCacheFile._load_index at every start (upstream issue open), and
# a write error (full disk, read-only directory) raises from Cache.save_overload after a compile that
# worked.  These wrappers turn both into a miss and an uncached kernel.  _load_index is also what
# Cache.save reads first, so a damaged index returning {} is what lets the next save rewrite it.
def _guard_load_index(original):
    def _load_index(self):
        try:
            overloads = original(self)
        except Exception as exc:  # any garbage in the file is just a cache miss
            _damaged(getattr(self, "_index_path", "?"), exc)
            return {}
        if not isinstance(overloads, dict):
            _damaged(getattr(self, "_index_path", "?"), TypeError("the index is not a mapping"))
            return {}
        return overloads
    return _load_index


def _guard_load_data(original):
    def _load_data(self, name):
        try:
            return original(self, name)
        except FileNotFoundError:
            raise   # removed under the index: numba's own load() already makes that a quiet miss
        except Exception as exc:  # any error reading the file
            _damaged(os.path.join(getattr(self, "_cache_path", ""), name), exc)
            return None
    return _load_data


def _guard_load_overload(original):
    def load_overload(self, sig, target_context):
        try:
            return original(self, sig, target_context)
        except Exception as exc:  # e.g. a data file that unpickles but cannot be rebuilt
            _damaged(str(self.cache_path), exc)
            return None
    return load_overload


def _guard_save_overload(original):
    def save_overload(self, sig, data):
        try:
            original(self, sig, data)
        except Exception as exc:  # the kernel is compiled; only its cache copy is lost
            self.disable()
            warn_once("unwritable", f"Numba cache in {self.cache_path} cannot be written ({_why(exc)}): "
                                    f"kernels that cannot be saved are compiled again at the next start")
    return save_overload


def _guard_enable_caching(original):
    def enable_caching(self):
        try:
            original(self)
        except Exception as exc:  # numba's "no locator available": no writable directory
            kernel = getattr(getattr(self, "py_func", None), "__qualname__", "a kernel")
            warn_once("uncached", f"no writable Numba cache directory for {kernel} "
                                  f"({type(exc).__name__}): compiled without a cache")
    return enable_caching


def _no_caching(self) -> None:
    """Dispatcher.enable_caching when no cache is possible: the dispatcher keeps its NullCache."""


_GUARDS = (("numba.core.caching", "IndexDataCacheFile", "_load_index", _guard_load_index),
           ("numba.core.caching", "IndexDataCacheFile", "_load_data", _guard_load_data),
           ("numba.core.caching", "Cache", "load_overload", _guard_load_overload),
           ("numba.core.caching", "Cache", "save_overload", _guard_save_overload),
           ("numba.core.dispatcher", "Dispatcher", "enable_caching", _guard_enable_caching))


def _install_guards(choice: Choice) -> None:
    """Wrap numba's cache methods (see above), or turn caching off if numba no longer has them."""
    targets = []
    for module, cls, name, guard in _GUARDS:
        owner = getattr(sys.modules.get(module), cls, None)
        if not callable(getattr(owner, name, None)):
            break
        targets.append((owner, name, guard))
    else:
        for owner, name, guard in targets:
            if not getattr(getattr(owner, name), "rtctl_guarded", False):
                wrapped = guard(getattr(owner, name))
                wrapped.rtctl_guarded = True
                setattr(owner, name, wrapped)
        if not choice.enabled:
            _disable_caching()
        return
    _disable_caching()
    warn_once("numba", f"numba {getattr(sys.modules.get('numba'), '__version__', '?')} has no {module}.{cls}."
                       f"{name} to guard: compiling without a cache")


def _disable_caching() -> None:
    dispatcher = getattr(sys.modules.get("numba.core.dispatcher"), "Dispatcher", None)
    if dispatcher is not None and hasattr(dispatcher, "enable_caching"):
        dispatcher.enable_caching = _no_caching


def _apply(choice: Choice) -> None:
    """Tell numba (through its environment, and its config if it is already loaded)."""
    if choice.cache_dir:
        os.environ["NUMBA_CACHE_DIR"] = choice.cache_dir
    else:
        os.environ.pop("NUMBA_CACHE_DIR", None)
    config = sys.modules.get("numba.core.config")
    if config is not None:
        config.CACHE_DIR = choice.cache_dir
    if choice.warning:
        warn_once("location", choice.warning)


class _OnNumbaImport:
    """A meta path finder (not subclassing importlib.abc's: slow to import) that chooses the
    location just before ``numba/__init__`` runs (numba reads its environment then), and guards
    numba's cache right after, before any kernel module can decorate."""

    def __init__(self):
        self._looking = False

    def find_spec(self, name, path=None, target=None):
        if name != "numba" or self._looking:
            return None
        self._looking = True
        try:
            spec = importlib.util.find_spec(name)     # the finders after this one
        finally:
            self._looking = False
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run_numba_init = loader.exec_module

        def exec_module(module):
            choice = choose()
            _apply(choice)
            run_numba_init(module)
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            _install_guards(choice)
        loader.exec_module = exec_module
        return spec


def install() -> None:
    """Set the policy up for this process: now if numba is loaded, else when it is imported."""
    if "numba.core.dispatcher" in sys.modules:
        choice = choose()
        _apply(choice)
        _install_guards(choice)
    elif not any(isinstance(f, _OnNumbaImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _OnNumbaImport())


install()
