"""Rollout kernel sources as files: generate them with CasADi, load them later without it.

``generate_rollout_sources`` emits the C and CUDA kernels (each precision) and a small JSON spec; ``write``
puts them in a directory (``<name>.json`` + one source per dialect × dtype), ``stale_files`` tells whether a
directory still matches (for ``mmppi codegen --check``), and ``read_rollout_sources`` loads them back with
no CasADi import — so a GPU machine without CasADi can run the kernels.

Spec fields (JSON): ``format`` (1), ``kind`` ("rollout"), ``name`` (step function name), ``kernel`` (C
symbol prefix: the kernel is ``<kernel>_rollout``), ``nx``, ``nu``, ``np``, ``names`` (input and output
names), ``signature`` (``Signature.to_json``), ``sources`` ({"c-float32": {"file", "sha256"}, ...}),
``hash`` (SHA-256 over all sources), ``function_sha256`` (``function_fingerprint`` of the step function the
sources were generated from: a loader that has CasADi can tell that the function changed since), ``meta``
(caller's free-form, JSON-serialisable data).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from codegen.build import atomic_write, source_hash
from codegen.emit import Signature
from codegen.kernels import c_identifier, check_step_signature
from codegen.ops import DIALECTS, DTYPES

FORMAT = 1
SUFFIX = {"c": ".c", "cuda": ".cu"}


@dataclass(frozen=True)
class RolloutSources:
    """Generated rollout kernel sources and their spec.

    Attributes:
        spec: JSON-serialisable description (see the module docstring).
        sources: ``"<dialect>-<dtype>"`` (e.g. ``"cuda-float32"``) → source text.
    """

    spec: dict[str, Any]
    sources: dict[str, str] = field(default_factory=dict)

    def source(self, dialect: str, dtype: str) -> str:
        """Source text for one dialect and precision; ValueError when it was not generated."""
        key = f"{dialect}-{dtype}"
        if key not in self.sources:
            raise ValueError(f"no {key} source for {self.spec['name']!r}; have {sorted(self.sources)}")
        return self.sources[key]

    @property
    def signature(self) -> Signature:
        return Signature.from_json(self.spec["signature"])

    def files(self) -> dict[str, str]:
        """File name → contents, spec included."""
        out = {entry["file"]: self.sources[key] for key, entry in self.spec["sources"].items()}
        out[self.spec["kernel"] + ".json"] = json.dumps(self.spec, indent=2, sort_keys=True) + "\n"
        return out

    def write(self, directory: str | os.PathLike[str]) -> list[Path]:
        """Write spec and sources into ``directory`` (created; each file replaced atomically)."""
        root = Path(directory)
        root.mkdir(parents=True, exist_ok=True)
        paths = []
        for name, text in self.files().items():
            atomic_write(root / name, text)
            paths.append(root / name)
        return paths

    def stale_files(self, directory: str | os.PathLike[str]) -> list[str]:
        """Files in ``directory`` that are missing or differ from these sources (empty: up to date)."""
        root = Path(directory)
        return [
            n
            for n, text in self.files().items()
            if not (root / n).is_file() or (root / n).read_text() != text
        ]


def generate_rollout_sources(
    step_fn: Any,
    dtypes: tuple[str, ...] = DTYPES,
    dialects: tuple[str, ...] = DIALECTS,
    meta: dict[str, Any] | None = None,
    block: int | None = None,
) -> RolloutSources:
    """Emit rollout kernels for ``step_fn`` in every requested dialect × precision.

    Args:
        step_fn: ``casadi.Function`` ``(x[nx], u[nu], k[1], p[np]) -> (x_next[nx], stage_cost[1])``.
        dtypes: subset of ``("float64", "float32")``.
        dialects: subset of ``("c", "cuda")``.
        meta: free-form JSON-serialisable data stored in the spec (e.g. state and parameter names).
        block: C samples per SIMD block (default per dtype).
    """
    from codegen.emit import as_sx_function
    from codegen.kernels import rollout_source
    from codegen.ops import Style

    step_fn = as_sx_function(step_fn)
    sources: dict[str, str] = {}
    sig = None
    for dialect in dialects:
        for dtype in dtypes:
            sources[f"{dialect}-{dtype}"], sig = rollout_source(step_fn, Style(dialect, dtype), block)
    if sig is None:
        raise ValueError("generate_rollout_sources: no dialect or dtype requested")
    spec = rollout_spec(sig, sources, meta)
    spec["function_sha256"] = function_fingerprint(step_fn)
    spec["generator_sha256"] = generator_fingerprint()
    return RolloutSources(spec, sources)


#: the modules whose code writes the kernel text (`generator_fingerprint`)
GENERATOR_MODULES = ("emit.py", "ops.py", "kernels.py", "sources.py")


def generator_fingerprint() -> str:
    """SHA-256 of the code generator's own source files (`GENERATOR_MODULES`): sources written by another
    generator, e.g. before a change to an op's template, are stale even for the same model function."""
    here = Path(__file__).parent
    return source_hash("".join((here / name).read_text() for name in GENERATOR_MODULES))


def function_fingerprint(fn: Any) -> str:
    """SHA-256 of a CasADi function's serialisation: the same for two builds of the same expressions, and
    different when any operation or constant changed (a CasADi release that serialises differently also
    changes it, which only costs a regeneration)."""
    return source_hash(fn.serialize())


def is_stale(sources: RolloutSources, step_fn: Any) -> bool:
    """Whether ``sources`` were generated from another function than ``step_fn``, or by another code
    generator than this one (or record neither)."""
    from codegen.emit import as_sx_function

    if sources.spec.get("generator_sha256") != generator_fingerprint():
        return True
    return sources.spec.get("function_sha256") != function_fingerprint(as_sx_function(step_fn))


def rollout_spec(
    sig: Signature, sources: dict[str, str], meta: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The JSON spec for rollout ``sources`` of a step with signature ``sig``."""
    nx, nu, n_p = check_step_signature(sig)
    kernel = c_identifier(sig.name)
    entries = {}
    for key, text in sorted(sources.items()):
        dialect, dtype = key.split("-")
        entries[key] = {"file": f"{kernel}_{dtype}{SUFFIX[dialect]}", "sha256": source_hash(text)}
    spec = {
        "format": FORMAT,
        "kind": "rollout",
        "name": sig.name,
        "kernel": kernel,
        "nx": nx,
        "nu": nu,
        "np": n_p,
        "names": {"inputs": [io.name for io in sig.inputs], "outputs": [io.name for io in sig.outputs]},
        "signature": sig.to_json(),
        "sources": entries,
        "hash": source_hash("".join(sources[k] for k in sorted(sources))),
        "meta": meta or {},
    }
    json.dumps(spec)  # fail here, not at write time, if meta is not serialisable
    return spec


def read_rollout_sources(path: str | os.PathLike[str]) -> RolloutSources:
    """Load sources written by ``RolloutSources.write`` (no CasADi needed).

    Args:
        path: the spec ``.json`` file, or a directory holding exactly one spec.

    Raises:
        ValueError: no or several specs, unknown format, or a source whose SHA-256 differs from the spec
            (edited or stale files).
    """
    path = Path(path)
    if path.is_dir():
        specs = [p for p in sorted(path.glob("*.json")) if _is_spec(p)]
        if len(specs) != 1:
            raise ValueError(
                f"{path}: expected exactly one rollout spec (*.json), found {[p.name for p in specs]}"
            )
        path = specs[0]
    spec = json.loads(path.read_text())
    if spec.get("format") != FORMAT or spec.get("kind") != "rollout":
        raise ValueError(f"{path}: not a rollout spec of format {FORMAT}")
    sources = {}
    for key, entry in spec["sources"].items():
        text = (path.parent / entry["file"]).read_text()
        if source_hash(text) != entry["sha256"]:
            raise ValueError(
                f"{path.parent / entry['file']}: contents do not match the spec's sha256 "
                "(edited or stale; regenerate the sources)"
            )
        sources[key] = text
    return RolloutSources(spec, sources)


def _is_spec(path: Path) -> bool:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("kind") == "rollout"
