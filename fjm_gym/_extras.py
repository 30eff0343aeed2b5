"""Imports of optional dependencies, each named by the extra of ``fjm-gym`` that installs it.

The core install (``pip install fjm-gym``) has only numpy, scipy, numba, gymnasium and tqdm: both envs,
Gymnasium's ``check_env``, the classic controllers, ``simulate`` and ``run_batch`` need nothing
more. Every other dependency belongs to an extra (``pyproject.toml``), and every module or command
that needs one imports it through :func:`require`, so that a missing one raises an ``ImportError``
that says which extra to install, and how, instead of a bare ``No module named 'torch'``. The
commands (``fjm-train``, ``fjm-benchmark``, …) check what they need before any work with
:func:`require_all` and print the message as one line.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Sequence
from types import ModuleType

__all__ = ["EXTRAS", "TORCH_EXTRAS", "MissingExtraError", "install_command", "require", "require_all"]

#: Extra -> the top-level modules it installs (as imported). Only these may be required.
EXTRAS: dict[str, tuple[str, ...]] = {
    "train": ("torch", "stable_baselines3", "tensorboard", "rich"),
    "plots": ("matplotlib",),
    "render": ("pygame",),
    "video": ("moviepy", "pygame"),
    "ray": ("ray",),
    "tune": ("optuna", "cmaes"),
    "docs": ("mkdocs", "mkdocstrings"),
    "examples": ("rl_zoo3", "sb3_contrib"),
    "test": ("pytest", "hypothesis", "sympy"),
}


#: Extras that install torch: its CPU build goes first (a plain ``torch`` requirement pulls a CUDA
#: build of several GB).
TORCH_EXTRAS = frozenset({"train", "examples", "test"})
#: PyTorch's index of CPU builds.
TORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"


def install_command(extras: Sequence[str]) -> str:
    """The command that installs ``extras`` from a clone of the repository (fjm-gym is installed
    from its repository), the CPU build of torch first where one of them needs torch."""
    command = f'pip install -e ".[{",".join(sorted(set(extras)))}]"'
    if TORCH_EXTRAS & set(extras):
        command = f"pip install torch --index-url {TORCH_CPU_INDEX} && {command}"
    return command


class MissingExtraError(ImportError):
    """Optional dependencies are not installed; the message names the extras and the pip command.

    A subclass of ``ImportError`` (and so of what ``except ImportError`` catches), with
    ``extra`` (e.g. ``"train"``; the first of ``extras``), ``extras`` (every extra missing, for an
    error that combines several: :func:`require_all`), ``missing`` (the modules that failed to
    import) and ``name`` (the first of them).

    :param extra: the extra, or several.
    :param module: the module that failed to import, or one per extra.
    :param cause: the import error (its ``name`` is the module really missing).
    """

    def __init__(self, extra: str | Sequence[str], module: str | Sequence[str], cause: ImportError | None = None) -> None:
        extras = (extra,) if isinstance(extra, str) else tuple(dict.fromkeys(extra))
        modules = (module,) if isinstance(module, str) else tuple(module)
        if len(modules) == 1:  # the package really missing (matplotlib for matplotlib.pyplot, or a dependency of it)
            modules = ((cause.name if cause is not None and cause.name else modules[0]).partition(".")[0],)
        missing = tuple(dict.fromkeys(modules))
        names = ", ".join(missing)
        verb = "is" if len(missing) == 1 else "are"
        which = (f"the {extras[0]!r} extra" if len(extras) == 1
                 else "the " + ", ".join(repr(e) for e in extras[:-1]) + f" and {extras[-1]!r} extras")
        torch = (", the CPU build of torch first (pip's default torch is a CUDA build of several GB)"
                 if TORCH_EXTRAS & set(extras) else "")
        super().__init__(
            f"{names} {verb} not installed: this needs {which} of fjm-gym; install {'it' if len(extras) == 1 else 'them'}"
            f" from the root folder of a clone of the fjm-gym repository{torch}: {install_command(extras)}",
            name=missing[0])
        self.extra = extras[0]
        self.extras = extras
        self.missing = missing

    @classmethod
    def combine(cls, errors: Sequence[MissingExtraError]) -> MissingExtraError:
        """One error naming every extra and module of ``errors``."""
        extras = [e for err in errors for e in err.extras]
        missing = list(dict.fromkeys(m for err in errors for m in err.missing))
        return cls(extras, missing)


def require(extra: str, module: str) -> ModuleType:
    """Import ``module`` (e.g. ``"matplotlib.pyplot"``), which the extra ``extra`` installs.

    :param extra: the extra of fjm-gym that installs the module: a key of :data:`EXTRAS`.
    :param module: dotted module name whose top-level package is one of ``EXTRAS[extra]``.
    :returns: the imported module.
    :raises MissingExtraError: (an ``ImportError``) when the module or one of its own
        dependencies is missing, naming the extra and the pip command that installs it.
    :raises ValueError: for an unknown extra or a module the extra does not install (a bug in
        the caller, not in the install).
    """
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; allowed: {sorted(EXTRAS)}")
    if module.partition(".")[0] not in EXTRAS[extra]:
        raise ValueError(f"module {module!r} is not installed by the {extra!r} extra (it installs {EXTRAS[extra]})")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        missing = exc.name or ""
        # Only a missing package is an install problem; any other ImportError (a broken install,
        # a bug in that package) is raised as it is.
        if isinstance(exc, ModuleNotFoundError) and missing.partition(".")[0] not in ("", "fjm_gym", "fjm_agents"):
            raise MissingExtraError(extra, module, exc) from exc
        raise


def require_all(needs: Iterable[tuple[str, str]]) -> list[ModuleType]:
    """Import every ``(extra, module)`` of ``needs`` (:func:`require`); when some are missing,
    one :class:`MissingExtraError` names them all.

    :param needs: pairs of an extra and a module it installs.
    :returns: the imported modules, in the order of ``needs``.
    :raises MissingExtraError: naming every missing extra and module.
    """
    modules, missing = [], []
    for extra, module in needs:
        try:
            modules.append(require(extra, module))
        except MissingExtraError as exc:
            missing.append(exc)
    if missing:
        raise MissingExtraError.combine(missing)
    return modules
