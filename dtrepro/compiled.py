"""CasADi functions compiled to C once per machine and cached on disk.

CasADi evaluates a :class:`casadi.Function` in its virtual machine, which costs ~0.3 ms per call
of the closed loop's step function for 8 vehicles — 3000 calls per simulated variant. Generated
C runs the same expression graph ~10x faster, but compiling it costs 1-3 s per process (CasADi's
own ``jit`` option compiles again in every process). :func:`compile_cached` generates the C
source, keys a shared library on the SHA-256 of that source (and of the compiler flags), builds
it with the system C compiler only when the cache has no such library, and loads it with
:func:`casadi.external`. The expression stays the one the numpy/CasADi model layer defines; only
its evaluation changes, so results agree with the VM to rounding (tests check this).

Building the expression graph and generating its C source costs 0.1-0.3 s per function and
process, even when the library is already cached. :func:`compiled_build` therefore keys a library
on *how the function is built* — the builder's name, its arguments and the source of its module
and of the ``dtrepro`` modules that one imports, transitively — and loads a cached library
without building the graph at all; only a cache miss builds, generates and compiles.

Cache directory: ``$DTREPRO_CACHE_DIR`` or ``~/.cache/dtrepro`` (``casadi/`` inside). Set
``DTREPRO_COMPILE=0`` to use the VM everywhere (also the automatic fallback when no C compiler
is found or compiling fails; a warning says so once).
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Hashable
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

# -O1: the generated C is long straight-line code, which gcc's -O2 passes compile ~1.7x slower
# (a 2.3 MB eq 7 trajectory: 14 vs 8 CPU-s) for no measurable gain in evaluation time; neither
# level reorders floating-point arithmetic, so both give the same bits
_FLAGS = ("-O1", "-fPIC", "-shared")


def cache_directory() -> Path:
    """Where compiled libraries are kept (created on demand)."""
    root = os.environ.get("DTREPRO_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "dtrepro"
    )
    return Path(root) / "casadi"


@lru_cache(maxsize=1)
def _compiler() -> str | None:
    if os.environ.get("DTREPRO_COMPILE", "1") == "0":
        return None
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


_warned: set[str] = set()


def _warn_once(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def _platform_key() -> list[str]:
    compiler = _compiler() or ""
    # a cache shared across machines (cluster home directories) must not mix architectures
    return [compiler, *_FLAGS, ca.__version__, platform.machine(), sys.platform]


def _build_library(fn: ca.Function, library: Path) -> bool:
    """Generate C for ``fn`` and compile it to ``library`` (atomically); False on failure."""
    compiler = _compiler()
    if compiler is None:
        return False
    generator = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    generator.add(fn)
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
            c_file = Path(tmp) / f"{fn.name()}.c"
            c_file.write_text(generator.dump())
            built = Path(tmp) / f"{fn.name()}.so"
            subprocess.run(
                [compiler, *_FLAGS, "-o", str(built), str(c_file), "-lm"],
                check=True,
                capture_output=True,
                timeout=600,
            )
            os.replace(built, library)  # atomic: concurrent builders never see half a file
    except (OSError, subprocess.SubprocessError) as exc:
        _warn_once(f"compiling CasADi function {fn.name()!r} failed ({exc}); using the VM")
        return False
    return True


def compile_cached(fn: ca.Function) -> ca.Function:
    """``fn`` evaluated by compiled C (built once per machine, then loaded from the cache).

    The library is keyed on the generated source, so ``fn`` is always built and its C generated
    (0.1-0.3 s for a large graph); :func:`compiled_build` skips both on a cache hit.

    Parameters
    ----------
    fn : casadi.Function
        Any code-generatable function (SX, MX, ``map`` of them).

    Returns
    -------
    casadi.Function
        A :func:`casadi.external` with the same name, inputs and outputs, or ``fn`` itself when
        compiling is switched off or impossible.
    """
    if _compiler() is None:
        return fn
    name = fn.name()
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    generator.add(fn)
    key = hashlib.sha256("\0".join([generator.dump(), *_platform_key()]).encode()).hexdigest()
    library = cache_directory() / f"{name}_{key[:20]}.so"
    if not library.exists() and not _build_library(fn, library):
        return fn
    return ca.external(name, str(library))


_IMPORT = re.compile(
    # from dtrepro.flow import ... / from dtrepro.estimation.lsq import ...
    r"^[ \t]*(?:from[ \t]+dtrepro\.([\w.]+)"
    # from dtrepro import (a, b) / from dtrepro import a as b
    r"|from[ \t]+dtrepro[ \t]+import[ \t]+(?:\(([\w\s,]+)\)|([\w ,]+))"
    r"|import[ \t]+dtrepro\.([\w.]+))",  # import dtrepro.flow
    re.M,
)


# an ``if TYPE_CHECKING:`` block (annotations only: no expression graph can depend on it)
_TYPE_ONLY_BLOCK = re.compile(
    r"^if[ \t]+(?:typing\.)?TYPE_CHECKING[ \t]*:[ \t]*\n(?:(?:[ \t]+\S.*)?\n)+", re.M
)


def _imported_modules(path: Path) -> set[str]:
    """The ``dtrepro`` modules a source file imports at run time, dotted below ``dtrepro``
    (``flow``, ``estimation.lsq``; any indentation; imports inside a top-level
    ``if TYPE_CHECKING:`` block are for annotations and not counted)."""
    found = set()
    source = _TYPE_ONLY_BLOCK.sub("", path.read_text())
    for sub, grouped, names, plain in _IMPORT.findall(source):
        if sub or plain:
            found.add(sub or plain)
        else:
            found.update(n.split()[0] for n in (grouped or names).split(",") if n.strip())
    return found


@lru_cache(maxsize=32)
def model_source_digest(module: str) -> str:
    """SHA-256 of a ``dtrepro`` module's source and of every ``dtrepro`` module it imports,
    transitively.

    Part of :func:`compiled_build`'s key: editing a module a builder's expression can depend on
    invalidates the libraries built from the old code; editing the CLI or the figures does not.
    """
    digest = hashlib.sha256()
    for name, path in sorted(module_source_files(module).items()):
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _module_file(package: Path, name: str) -> Path | None:
    """The source file of ``dtrepro.<name>`` (``name`` dotted): a module file, or a package's
    ``__init__.py``; None when there is none."""
    base = package.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def module_source_files(module: str) -> dict[str, Path]:
    """The source files of a ``dtrepro`` module and of every ``dtrepro`` module it imports,
    transitively, by dotted name below ``dtrepro``: each module of a package (e.g.
    ``estimation.lsq``) is its own file, and a package imported by name (``config``) is its
    ``__init__.py`` and what that imports."""
    package = Path(__file__).resolve().parent
    found: dict[str, Path] = {}
    todo = [module.removeprefix("dtrepro.")]
    while todo:
        name = todo.pop()
        path = None if name in found else _module_file(package, name)
        if path is None:
            continue
        found[name] = path
        todo.extend(_imported_modules(path))
    return found


def compiled_build(build: Callable[..., ca.Function], *args: Hashable) -> ca.Function:
    """Compiled C for ``build(*args)``, loaded from the cache without building the graph.

    Parameters
    ----------
    build : callable
        A module-level function of a ``dtrepro`` module returning a code-generatable
        :class:`casadi.Function` that depends only on its arguments and on the code of that
        module and the ``dtrepro`` modules it imports.
    *args : hashable
        Its arguments; their ``repr`` is part of the key (ints, floats, strings, tuples).

    Returns
    -------
    casadi.Function
        A :func:`casadi.external` (same name, inputs and outputs as ``build(*args)``), or
        ``build(*args)`` itself when compiling is switched off or impossible.
    """
    if _compiler() is None:
        return build(*args)
    label = f"{build.__module__}.{build.__qualname__}{args!r}"
    key = hashlib.sha256(
        "\0".join([label, model_source_digest(build.__module__), *_platform_key()]).encode()
    ).hexdigest()[:20]
    directory = cache_directory()
    found = sorted(directory.glob(f"*__{key}.so")) if directory.is_dir() else []
    if found:
        return ca.external(found[0].name[: -len(f"__{key}.so")], str(found[0]))
    fn = build(*args)
    library = directory / f"{fn.name()}__{key}.so"
    if not _build_library(fn, library):
        return fn
    return ca.external(fn.name(), str(library))


class BufferedFunction:
    """Low-overhead repeated evaluation of a dense CasADi function on numpy data.

    Converting numpy arguments to CasADi matrices costs ~10 µs per argument and call, more than
    evaluating a compiled step for 8 vehicles (~5 µs). This wrapper binds preallocated
    column-major buffers once (:meth:`casadi.Function.buffer`) and copies the arguments into them
    on each call. Inputs are bound by name (:meth:`bind`, ``f(name=value)``), so a caller never
    depends on the input order of the function it calls.

    Parameters
    ----------
    fn : casadi.Function
        A function with dense inputs and outputs (e.g. the ``map`` of a per-vehicle function).
    """

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.shapes_in = [tuple(fn.size_in(i)) for i in range(fn.n_in())]
        self.shapes_out = [tuple(fn.size_out(i)) for i in range(fn.n_out())]
        self._names = {fn.name_in(i): i for i in range(fn.n_in())}
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"input {fn.name_in(i)!r} of {fn.name()!r} is not dense")
        self._in = [np.zeros(int(np.prod(s))) for s in self.shapes_in]
        self._out = [np.zeros(int(np.prod(s))) for s in self.shapes_out]
        self._in_views = [
            b.reshape(s, order="F") for b, s in zip(self._in, self.shapes_in, strict=True)
        ]
        self._out_views = [
            b.reshape(s, order="F") for b, s in zip(self._out, self.shapes_out, strict=True)
        ]
        self._views_by_name = {name: self._in_views[i] for name, i in self._names.items()}
        self._eval = None
        if hasattr(fn, "buffer"):
            buffer, evaluate = fn.buffer()
            for i, b in enumerate(self._in):
                buffer.set_arg(i, memoryview(b))
            for i, b in enumerate(self._out):
                buffer.set_res(i, memoryview(b))
            self._buffer, self._eval = buffer, evaluate

    @staticmethod
    def _assign(view: np.ndarray, value: np.ndarray | float) -> None:
        if np.ndim(value) == 1 and view.shape[1] == 1:
            value = np.reshape(value, (-1, 1))  # a 1-D array is a column, as in CasADi
        view[...] = value

    def _index(self, input_: int | str) -> int:
        if isinstance(input_, str):
            try:
                return self._names[input_]
            except KeyError:
                raise KeyError(f"{self.fn.name()} has no input {input_!r}") from None
        return input_

    def bind(self, input_: int | str, value: np.ndarray | float) -> None:
        """Set input ``input_`` (its name, or its index) once; later calls that do not name it
        keep it."""
        self._assign(self._in_views[self._index(input_)], value)

    def __call__(
        self, *args: np.ndarray | float | None, **inputs: np.ndarray | float
    ) -> tuple[np.ndarray, ...]:
        """Evaluate, with the inputs given by name (``f(x=..., dt=...)``: inputs not named keep
        their value from :meth:`bind` or the previous call) or all of them by position (``None``
        keeps a value). Arguments broadcast to the input shapes (1-D arrays as columns). Returns
        copies of the outputs."""
        if args and inputs:
            raise TypeError(f"{self.fn.name()}: give the inputs by name or all by position")
        if args:
            if len(args) != len(self._in):
                raise TypeError(
                    f"{self.fn.name()} takes {len(self._in)} arguments, got {len(args)}"
                )
            for view, value in zip(self._in_views, args, strict=True):
                if value is not None:
                    self._assign(view, value)
        by_name = self._views_by_name
        for name, value in inputs.items():
            view = by_name.get(name)
            if view is None:
                raise KeyError(f"{self.fn.name()} has no input {name!r}")
            self._assign(view, value)
        if self._eval is None:  # CasADi without FunctionBuffer: the ordinary call
            res = self.fn(*self._in_views)
            res = res if isinstance(res, (list, tuple)) else [res]
            return tuple(
                np.asarray(r, dtype=float).reshape(s)
                for r, s in zip(res, self.shapes_out, strict=True)
            )
        self._eval()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"evaluating {self.fn.name()!r} failed (code {self._buffer.ret()})")
        return tuple(v.copy() for v in self._out_views)
