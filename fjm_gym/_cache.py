"""Where numba caches this project's compiled kernels, and when a cached kernel is stale.

Numba keys a cached kernel on the source of the file that defines it. Our kernels inline kernels
of other files (:data:`fjm_gym._jit.njit_inline`) and read constants of other modules, so an edit
of ``dynamics.py`` must also invalidate the cached env step of ``step_kernel.py``.
:class:`ProjectCacheLocator` therefore stamps every kernel of the packages ``fjm_gym`` and
``fjm_agents`` with a hash of the sources it reaches: its own file and every module of the two
packages that file imports, directly or through others (:func:`reached_sources`, read from the
sources without running them). An edit recompiles the kernels whose modules reach the edited file
and no others: an edit of a controller leaves FJM-v0's kernels (``fjm_gym`` never imports
``fjm_agents``) cached. Kernels of other packages keep numba's own locators. The sources are
hashed when this module is imported; a process loads or saves a cached kernel only while the
sources it reaches are still those on disk, so that a module imported after an edit (whose
kernels then mix old and new code) never serves or stores code under a stamp that does not
describe it.

The cache directory is the first usable of:

1. ``FJM_GYM_CACHE_DIR`` (a subdirectory per source directory);
2. numba's ``NUMBA_CACHE_DIR``, if set (the same layout);
3. ``__pycache__`` beside each source file (numba's default);
4. the user cache directory (``~/.cache/fjm_gym`` on Linux);
5. a private directory of the user in the system's temporary directory.

Usable means: every directory of the packages' sources gets a cache directory that can be
created and written. If a location set by a variable is not usable, or only 5 is, or none is
(then nothing is cached: every process compiles anew), one :class:`KernelCacheWarning` says so.

Processes may share a cache: the test suite's workers, the processes of a
``SubprocVecEnv`` or of a sweep, each compiling on its first run. Numba's own index is read,
extended and written back without a lock, and numbers its data files by the index's size, so two
processes saving at once can lose an entry or leave one pointing at the other's code
(:class:`SharedIndexDataCacheFile` locks the save and names each data file uniquely).
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import importlib.util
import os
import stat
import tempfile
import uuid
import warnings
from pathlib import Path
from typing import Iterator

try:
    import fcntl
except ImportError:  # Windows: numba's behaviour, without the lock
    fcntl = None

from numba.core import caching, config
from numba.misc.appdirs import AppDirs

__all__ = ["KernelCacheWarning", "ProjectCacheLocator", "SharedIndexDataCacheFile", "ProjectFunctionCache",
           "project_cache", "CACHE_ROOT", "CACHING", "reached_sources", "stamp_of", "sources_unchanged", "install"]

#: The packages whose kernels this locator caches (import names; the repository's ``agents/``
#: folder is installed as ``fjm_agents``, see pyproject.toml).
PACKAGES = ("fjm_gym", "fjm_agents")


class KernelCacheWarning(UserWarning):
    """The compiled kernels cannot be cached where asked, or cannot be cached at all."""


def _package_dirs() -> tuple[str, ...]:
    """The source folders of :data:`PACKAGES`, found without importing them (an installed
    ``fjm_agents`` may live in a folder of another name, e.g. ``agents/`` of a checkout)."""
    dirs = [str(Path(__file__).resolve().parent)]
    for name in PACKAGES[1:]:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is not None and spec.submodule_search_locations:
            dirs.extend(str(Path(d).resolve()) for d in spec.submodule_search_locations)
    return tuple(dirs)


def _sources(package_dirs: tuple[str, ...]) -> list[Path]:
    return sorted(p for d in package_dirs for p in Path(d).rglob("*.py") if "__pycache__" not in p.parts)


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _file_state(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


def _subdir(root: str, source_dir: str) -> str:
    """A cache directory under ``root`` for the sources of ``source_dir`` (numba's layout)."""
    return os.path.join(root, caching._CacheLocator.get_suitable_cache_subpath(os.path.join(source_dir, "x.py")))


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _private_temp_root() -> str | None:
    """``<tmp>/fjm_gym-cache-<user>``, created for this user alone (others could plant code in a
    shared one: numba's cache files are unpickled). None if no such directory can be had."""
    try:
        user = str(os.getuid()) if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
        root = os.path.join(tempfile.gettempdir(), f"fjm_gym-cache-{user}")
        os.makedirs(root, mode=0o700, exist_ok=True)
        st = os.lstat(root)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode):  # a symbolic link or a file planted there
        return None
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)):
        return None
    return root


def choose_cache_root(source_dirs: list[str], explicit: str | None, numba_dir: str | None,
                      user_dir: str | None, temp_root) -> tuple[str | None, str | None]:
    """The cache root (``""`` for ``__pycache__`` beside the sources, None for no caching) and the
    warning to give about it (None if none).

    :param source_dirs: every directory holding sources of the packages.
    :param explicit: ``FJM_GYM_CACHE_DIR`` or None; :param numba_dir: ``NUMBA_CACHE_DIR`` or None.
    :param user_dir: the user cache directory or None.
    :param temp_root: a callable returning the private temporary root, or None if there is none.
    """
    def usable(root: str) -> bool:
        return all(_writable(_subdir(root, d) if root else os.path.join(d, "__pycache__")) for d in source_dirs)

    unusable = []
    for name, root in (("FJM_GYM_CACHE_DIR", explicit), ("NUMBA_CACHE_DIR", numba_dir)):
        if root:
            root = os.path.abspath(root)
            if usable(root):
                return root, (f"{unusable[0]} is not writable; caching compiled kernels in {name}={root}"
                              if unusable else None)
            unusable.append(f"{name}={root}")
    for root in ("", user_dir):
        if root is not None and usable(root):
            return root, (f"{' and '.join(unusable)}: not writable; caching compiled kernels in "
                          f"{'__pycache__ beside the sources' if not root else root}" if unusable else None)
    tried = unusable + [f"__pycache__ beside the sources ({source_dirs[0]})"] + ([user_dir] if user_dir else [])
    temp = temp_root()
    if temp is not None and usable(temp):
        return temp, (f"no writable cache location among {', '.join(tried)}; caching compiled kernels in the "
                      f"temporary directory {temp} (set FJM_GYM_CACHE_DIR to a writable directory to keep them)")
    return None, (f"no writable cache location among {', '.join(tried)} or a temporary directory: compiled "
                  f"kernels are not cached, every process compiles them anew (set FJM_GYM_CACHE_DIR to a "
                  f"writable directory)")


_PACKAGE_DIRS = _package_dirs()
_TOP = Path(_PACKAGE_DIRS[0]).parent
#: Every source of :data:`PACKAGES` at import, with its digest and ``stat`` state: what the
#: kernels compiled in this process are built from (a file read later is checked against it).
_SNAPSHOT: dict[Path, tuple[str, tuple[int, int] | None]] = {
    path: (_file_digest(path), _file_state(path)) for path in _sources(_PACKAGE_DIRS)}


def _module_files() -> dict[str, Path]:
    """Import name -> source file, for every module of :data:`PACKAGES` (``fjm_agents`` lives in
    the checkout's ``agents/``)."""
    names = {}
    for package, folder in zip(PACKAGES, _PACKAGE_DIRS):
        for path in _SNAPSHOT:
            if path.is_relative_to(folder):
                parts = path.relative_to(folder).with_suffix("").parts
                if parts[-1] == "__init__":
                    parts = parts[:-1]
                names[".".join((package, *parts))] = path
    return names


_MODULES = _module_files()
_FILE_MODULES = {path: name for name, path in _MODULES.items()}


def _module_level(tree: ast.AST):
    """The nodes of ``tree`` outside function bodies: a kernel sees its module's globals, which
    only module-level code binds (an import inside a function binds a local of that function)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        todo.extend(child for child in ast.iter_child_nodes(node)
                    if not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))


def _imported_modules(path: Path) -> set[str]:
    """The modules of :data:`PACKAGES` that the source ``path`` imports at module level (static:
    the file is parsed, not run), with the package of a name imported from a package."""
    module = _FILE_MODULES.get(path, "")
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in _module_level(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # a relative import
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)  # a submodule imported by name
    return {name for name in found if name in _MODULES}


@functools.lru_cache(maxsize=None)
def reached_sources(path: Path) -> tuple[Path, ...]:
    """The sources a kernel defined in ``path`` may inline or read: ``path`` and every module of
    :data:`PACKAGES` it imports, directly or through others (sorted). A kernel reaches other
    kernels and constants only through its module's imports (numba compiles what a kernel's
    globals name), so an edit of any other file leaves it fresh."""
    seen = {path}
    todo = [path]
    while todo:
        for name in _imported_modules(todo.pop()):
            dep = _MODULES[name]
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return tuple(sorted(seen))


def _digest(path: Path) -> str:
    """The digest of ``path`` as this process read it (the snapshot at import; a file that did not
    exist then, at its first use)."""
    if path not in _SNAPSHOT:
        _SNAPSHOT[path] = (_file_digest(path), _file_state(path))
    return _SNAPSHOT[path][0]


def stamp_of(paths: tuple[Path, ...]) -> str:
    """SHA-256 over the sources ``paths`` (each one's path in the package and its digest)."""
    h = hashlib.sha256()
    for path in paths:
        h.update(Path(os.path.relpath(path, _TOP)).as_posix().encode() + b"\0" + _digest(path).encode() + b"\0")
    return h.hexdigest()


def sources_unchanged(paths: tuple[Path, ...]) -> bool:
    """Whether the sources ``paths`` on disk are still what this process read (a cheap ``stat``
    of each first; the digest again only for a file that was touched)."""
    for path in paths:
        digest, state = _SNAPSHOT.get(path, (None, None))
        now = _file_state(path)
        if now is None:
            return False
        if now != state:
            try:
                if _file_digest(path) != digest:
                    return False
            except OSError:
                return False
            _SNAPSHOT[path] = (digest, now)
    return True


class _Stamp:
    """What numba stores with a cached kernel of ours and compares at load: equal to a stored
    stamp only if that is the digest of the sources the kernel reaches (:func:`reached_sources`)
    and those are still what this process read; stored as that digest, or, if they changed since
    this process read them, as a value no process matches."""

    __slots__ = ("paths", "digest")
    __hash__ = None

    def __init__(self, paths: tuple[Path, ...]) -> None:
        self.paths = paths
        self.digest = stamp_of(paths)

    def __eq__(self, other: object) -> bool:
        return other == self.digest and sources_unchanged(self.paths)

    def __ne__(self, other: object) -> bool:
        return not self.__eq__(other)

    def __reduce__(self):
        return str, (self.digest if sources_unchanged(self.paths) else "sources changed after import: never fresh",)

    def __repr__(self) -> str:
        return f"<fjm_gym sources {self.digest[:12]} of {len(self.paths)} files>"


_user_cache = AppDirs(appname="fjm_gym", appauthor=False).user_cache_dir
_root, _warning = choose_cache_root(
    sorted({str(p.parent) for p in _SNAPSHOT}), os.environ.get("FJM_GYM_CACHE_DIR") or None,
    config.CACHE_DIR or None, _user_cache, _private_temp_root)
#: Whether the kernels are cached on disk at all.
CACHING = _root is not None
#: The cache root: "" for ``__pycache__`` beside each source file, None when not caching.
CACHE_ROOT = _root
if _warning is not None:
    warnings.warn(_warning, KernelCacheWarning, stacklevel=2)
_OURS = tuple(os.path.join(os.path.realpath(d), "") for d in _PACKAGE_DIRS)


class ProjectCacheLocator(caching._CacheLocator):
    """Numba cache locator for the kernels of :data:`PACKAGES` (others get numba's locators):
    stamped with the digest of the sources each reaches (:func:`reached_sources`), stored under
    :data:`CACHE_ROOT`."""

    def __init__(self, py_func, py_file: str) -> None:
        self._py_file = py_file
        self._reaches = getattr(py_func, "__fjm_reaches__", None)  # a specialised copy (fjm_gym._jit.specialise)
        self._lineno = py_func.__code__.co_firstlineno
        source_dir = os.path.dirname(os.path.realpath(py_file))
        self._cache_path = os.path.join(source_dir, "__pycache__") if not CACHE_ROOT else _subdir(CACHE_ROOT,
                                                                                                  source_dir)

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> _Stamp:
        if self._reaches is not None:
            return _Stamp(tuple(sorted(self._reaches)))
        return _Stamp(reached_sources(Path(os.path.realpath(self._py_file))))

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file: str):
        if not CACHING or not os.path.realpath(py_file).startswith(_OURS):
            return None
        return cls(py_func, py_file)


@contextlib.contextmanager
def _locked(path: str) -> Iterator[None]:
    """An exclusive lock of the file ``path`` (created if missing) across processes."""
    if fcntl is None:
        yield
        return
    with open(path, "a+b") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        except OSError:  # a file system without locks (some NFS, FUSE): unlocked, as numba saves on Windows
            yield
            return
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


class SharedIndexDataCacheFile(caching.IndexDataCacheFile):
    """Numba's index and data files of one kernel, safe for processes that share them.

    A save holds a lock on the index (``<index>.lock``) while it reads the index, writes the data
    file and then the index: no save is lost, and no index entry is seen before its data. Each data
    file gets a name of its own (numba's counts up from 1 and starts again after an edit, so a
    process holding an older index could read another kernel's code under a reused name); the
    files no entry of the index names any more are removed by the save. A load needs no lock:
    files are replaced atomically, and a name is reused only for the same kernel's same key.
    """

    def save(self, key, data) -> None:
        with _locked(self._index_path + ".lock"):
            overloads = self._load_index()
            data_name = overloads.get(key) or f"{self._index_name[:-len('.nbi')]}.{uuid.uuid4().hex[:16]}.nbc"
            self._save_data(data_name, data)
            overloads[key] = data_name
            self._save_index(overloads)
            self._remove_unnamed(set(overloads.values()))

    def _remove_unnamed(self, named: set[str]) -> None:
        prefix = self._index_name[:-len(".nbi")] + "."
        try:
            names = os.listdir(self._cache_path)
        except OSError:
            return
        for name in names:
            if name.startswith(prefix) and name.endswith(".nbc") and name not in named:
                with contextlib.suppress(OSError):
                    os.unlink(os.path.join(self._cache_path, name))


class ProjectFunctionCache(caching.FunctionCache):
    """Numba's per-kernel cache with :class:`SharedIndexDataCacheFile` as its files."""

    def __init__(self, py_func) -> None:
        super().__init__(py_func)
        old = self._cache_file
        self._cache_file = SharedIndexDataCacheFile(self._cache_path, old._index_name[:-len(".nbi")],
                                                    old._source_stamp)


def project_cache(py_func) -> ProjectFunctionCache | None:
    """The cache of a kernel of :data:`PACKAGES` (None for another function, one numba cannot
    cache at all (code run by ``exec``), or without caching)."""
    if not CACHING:
        return None
    try:
        cache = ProjectFunctionCache(py_func)
    except RuntimeError:  # no locator for its source
        return None
    return cache if isinstance(cache._impl.locator, ProjectCacheLocator) else None


def install() -> None:
    """Put :class:`ProjectCacheLocator` first in numba's list of locators (once)."""
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")  # the name before numba 0.61
    classes = impl._locator_classes
    # without an earlier instance of this class (from a reload of this module)
    classes[:] = [ProjectCacheLocator] + [c for c in classes if not (c.__module__ == __name__ and
                                                                       c.__name__ == ProjectCacheLocator.__name__)]
    if getattr(config, "CACHE_LOCATOR_CLASSES", ""):
        warnings.warn("NUMBA_CACHE_LOCATOR_CLASSES is set: numba then ignores fjm_gym's cache locator, and a kernel "
                      "cached before an edit of a kernel it inlines from another file can be served stale",
                      KernelCacheWarning, stacklevel=2)


install()
