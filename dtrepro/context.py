"""What a stage is handed and how every artifact is written: :class:`StageContext`,
:class:`ArtifactWriter`, the per-stage random streams (:func:`stage_rng`), atomic writes and the
deterministic text formats (JSON with sorted keys, CSV with 9 significant digits, one-line YAML).

This module sits below the stages, the runner and the presentation layer (docs/architecture.md):
a stage imports it to read its inputs and write its artifacts, the runner builds the context and
schedules the work, the figures and the sweep write through the same writer. It holds no science
and knows nothing of stage order, provenance or the manifest (:mod:`dtrepro.runner`).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import yaml

if TYPE_CHECKING:
    from dtrepro.config import Scenario


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def json_dumps(obj: Any) -> str:
    """Deterministic JSON (sorted keys, numpy scalars and arrays converted)."""

    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return json.dumps(obj, sort_keys=True, indent=2, default=default) + "\n"


def _numeric_csv(columns: list[str], values: np.ndarray) -> str:
    """Header + rows of ``%.9g`` numbers (as ``np.savetxt``, ~2x faster: one %-operation)."""
    head = ",".join(str(c) for c in columns) + "\n"
    row = ",".join(["%.9g"] * values.shape[1]) + "\n"
    return head + (row * values.shape[0]) % tuple(values.ravel().tolist())


def _csv_field(value: Any) -> str:
    if value is None or (isinstance(value, float) and value != value):
        return ""
    if isinstance(value, float):
        return f"{value:.9g}"
    return str(value)


def _records_csv(rows: list[Mapping[str, Any]]) -> str:
    """Rows of mixed values as ``pd.DataFrame(rows).to_csv(index=False, float_format="%.9g")``
    writes them: columns in order of first appearance, missing or NaN values empty."""
    import csv

    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(columns)
    for row in rows:
        out.writerow([_csv_field(row.get(c)) for c in columns])
    return buf.getvalue()


@dataclass
class ArtifactWriter:
    """Writes a stage's artifacts atomically into ``directory`` and records their hashes."""

    directory: Path
    base: Path | None = None
    written: dict[str, str] = field(default_factory=dict)
    readings: Mapping[str, Any] = field(default_factory=dict)
    """The reading switches of the stage's sections, added to every ``metrics.json`` it writes
    as ``"reading.<path>": value`` (:func:`dtrepro.readings.reading_values`)."""

    def _record(self, path: Path) -> Path:
        base = self.base if self.base is not None else self.directory.parent
        self.written[path.relative_to(base).as_posix()] = sha256_file(path)
        return path

    def bytes(self, name: str, data: bytes) -> Path:
        path = self.directory / name
        atomic_write_bytes(path, data)
        return self._record(path)

    def text(self, name: str, text: str) -> Path:
        return self.bytes(name, text.encode())

    def json(self, name: str, obj: Any) -> Path:
        if Path(name).name == "metrics.json" and self.readings:
            obj = {**obj, **{f"reading.{k}": v for k, v in self.readings.items()}}
        return self.text(name, json_dumps(obj))

    def csv(self, name: str, table: Any) -> Path:
        """Write a table as CSV (numbers with 9 significant digits, header, no index).

        ``table`` is a pandas DataFrame, a mapping of column name to 1-D array, or a list of row
        mappings (columns in order of first appearance, a missing value an empty field). The
        last two never import pandas (~0.2 s) and give the bytes ``DataFrame.to_csv`` would.
        """
        if isinstance(table, list):
            keys = list(table[0]) if table else []
            if keys and all(
                list(row) == keys and all(isinstance(v, int | float) for v in row.values())
                for row in table
            ):  # all numbers (bools too): as a numeric DataFrame
                table = {k: np.array([row[k] for row in table], dtype=float) for k in keys}
            else:
                return self.text(name, _records_csv(table))
        if isinstance(table, Mapping):
            columns = {key: np.asarray(value) for key, value in table.items()}
            if all(v.dtype.kind in "biuf" for v in columns.values()) and columns:
                values = np.column_stack([v.astype(float) for v in columns.values()])
                return self.text(name, _numeric_csv(list(columns), values))
            n = len(next(iter(columns.values()))) if columns else 0
            rows = [{k: v[i].item() for k, v in columns.items()} for i in range(n)]
            return self.text(name, _records_csv(rows))
        from pandas.api.types import is_bool_dtype, is_numeric_dtype

        numeric = all(is_numeric_dtype(t) or is_bool_dtype(t) for t in table.dtypes)
        if numeric and len(table.columns):
            return self.text(name, _numeric_csv(list(table.columns), table.to_numpy(dtype=float)))
        buf = io.StringIO()
        table.to_csv(buf, index=False, float_format="%.9g", lineterminator="\n")
        return self.text(name, buf.getvalue())

    def figure(self, stem: str, fig: Any) -> list[Path]:
        """Save a matplotlib figure as ``stem.png`` and ``stem.pdf`` (deterministic metadata).

        PNG uses zlib level 1: encoding at the default level took ~2/3 of a figure's PNG time
        for ~20 % smaller files. The inert placeholder layout engine that ``tight_layout`` leaves
        behind is dropped first: with any layout engine set, every ``savefig`` draws the figure
        twice (a layout pass, then the real one), ~1/3 of the saving time; the files are the same.
        """
        from matplotlib.layout_engine import PlaceHolderLayoutEngine

        if isinstance(fig.get_layout_engine(), PlaceHolderLayoutEngine):
            fig.set_layout_engine(None)
        paths = []
        for ext, extra in (
            ("png", {"metadata": {"Software": None}, "pil_kwargs": {"compress_level": 1}}),
            ("pdf", {"metadata": {"CreationDate": None, "Producer": None}}),
        ):
            buf = io.BytesIO()
            fig.savefig(buf, format=ext, dpi=150, **extra)
            paths.append(self.bytes(f"{stem}.{ext}", buf.getvalue()))
        return paths


def yaml_text(value: Any) -> str:
    """A value as one line of YAML that ``--set`` parses back to the same value."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 20).strip()
    return text[: -len("...")].strip() if text.endswith("...") else text


class WorkScheduler(Protocol):
    """What a stage's context reaches of the runner's scheduler
    (:class:`dtrepro.runner.FigureScheduler`): worker processes and the figure schedule."""

    @property
    def parallel(self) -> bool:
        """Whether :meth:`submit` runs work in a worker process."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run ``fn(*args)`` in a worker process (a Future)."""

    def done(self, unit: str) -> None:
        """The artifact unit ``unit`` (a stage, or ``sim/<variant>``) is on disk."""


@dataclass
class StageContext:
    """What a stage gets: where its outputs go, where other stages' outputs are, its RNG, and
    (from the runner) a way to report finished artifact units and to run work in a worker."""

    cfg: Scenario
    scenario_dir: Path
    stage: str
    writer: ArtifactWriter
    rng: np.random.Generator
    progress: Callable[[str, int], Any] | None = None
    scheduler: WorkScheduler | None = None
    rng_namespace: str | None = None

    def input_path(self, stage: str, name: str) -> Path:
        path = self.scenario_dir / stage / name
        if not path.is_file():
            raise FileNotFoundError(
                f"{path} is missing: run the '{stage}' stage first "
                f"(e.g. `dtrepro run {self.cfg.name}`)"
            )
        return path

    def read_json(self, stage: str, name: str) -> Any:
        """The JSON artifact ``<stage>/<name>``."""
        return json.loads(self.input_path(stage, name).read_text())

    def sub_rng(self, key: str) -> np.random.Generator:
        """An independent generator for a named part of the stage (stable across code changes)."""
        return stage_rng(self.cfg.seed, f"{self.rng_namespace or self.stage}/{key}")

    @property
    def parallel(self) -> bool:
        """Whether :meth:`offload` runs work in a worker process."""
        return self.scheduler is not None and self.scheduler.parallel

    def offload(self, fn: Callable[..., Any], *args: Any):
        """Run ``fn(*args)`` in a worker process (a Future; arguments pickled); needs
        :attr:`parallel`."""
        assert self.scheduler is not None
        return self.scheduler.submit(fn, *args)

    def artifacts_done(self, unit: str) -> None:
        """The sub-folder ``unit`` of this stage (e.g. a sim variant) is complete: the runner
        may start the figures that read it."""
        if self.scheduler is not None:
            self.scheduler.done(f"{self.stage}/{unit}")


def stage_rng(seed: int, name: str) -> np.random.Generator:
    """Child generator of the root seed for a named stage: adding a stage never shifts another."""
    return np.random.default_rng(
        np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),))
    )
