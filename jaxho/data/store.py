"""The expert store: one Zarr group, one array per quantity, indexed by attempt.

Every array's first axis is the attempt index ``0 .. capacity-1``; only the first ``committed``
attempts are data. Writes go block by block: the arrays' slices first, then the ``committed``
counter in the group's attributes (Zarr's local store replaces files atomically), so a process killed
at any point leaves the store at its last commit and a reader never sees half an attempt.
The group's attributes also record the config, its fingerprint, the seed and the status table.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, config_from_stored
from ..errors import StoreError
from ..paths import out_directory

FORMAT = "jaxho-expert-store/1"
IDENTITY_SECTIONS = ("uav", "ugv", "nlp", "ipopt", "tasks")
#: a scene store (``jaxho generate --scenes``) is also identified by its obstacles' settings
SCENE_IDENTITY = IDENTITY_SECTIONS + ("obstacles",)


def identity(scenes: bool) -> tuple[str, ...]:
    """The config sections a store of that kind is identified by."""
    return SCENE_IDENTITY if scenes else IDENTITY_SECTIONS

#: IPOPT's return statuses (CasADi's names); anything else is stored as "Error".
STATUSES = (
    "Solve_Succeeded", "Solved_To_Acceptable_Level", "Infeasible_Problem_Detected",
    "Search_Direction_Becomes_Too_Small", "Diverging_Iterates", "User_Requested_Stop", "Feasible_Point_Found",
    "Maximum_Iterations_Exceeded", "Restoration_Failed", "Error_In_Step_Computation", "Maximum_CpuTime_Exceeded",
    "Maximum_WallTime_Exceeded", "Not_Enough_Degrees_Of_Freedom", "Invalid_Problem_Definition", "Invalid_Option",
    "Invalid_Number_Detected", "Unrecoverable_Exception", "NonIpopt_Exception_Thrown", "Insufficient_Memory",
    "Internal_Error", "Error",
)


def status_code(status: str) -> int:
    return STATUSES.index(status) if status in STATUSES else STATUSES.index("Error")


def fields(cfg: Config) -> dict[str, tuple[tuple[int, ...], str]]:
    """Per-attempt arrays: name -> (per-attempt shape, dtype)."""
    from ..formulation import formulation

    L = formulation(cfg).layout()  # the multipliers are those of the store's formulation (nlp.mesh)
    N = L.N
    return {
        "task": ((32,), "f8"),
        "task_index": ((), "i8"),
        "success": ((), "bool"),
        "status": ((), "i1"),
        "iterations": ((), "i4"),
        "solve_time": ((), "f8"),
        "cost": ((3,), "f8"),  # time, kappa, state
        "handover_index": ((), "i4"),
        "x_uav": ((N + 1, 12), "f8"),
        "x_ugv": ((N + 1, 4), "f8"),
        "u_uav": ((N, 4), "f8"),
        "u_ugv": ((N, 2), "f8"),
        "eps": ((N,), "f8"),
        "kappa": ((N + 1,), "f8"),
        "nu": ((N,), "f8"),
        "dt": ((N,), "f8"),
        "lam_x": ((L.n_w,), "f8"),
        "lam_g": ((L.n_g,), "f8"),
    }


def _zarr():
    import zarr

    return zarr


@dataclass
class Store:
    path: Path
    group: Any
    cfg: Config
    seed: int

    # ------------------------------------------------------------------ open / create
    @classmethod
    def open(cls, path: str | Path, cfg: Config | None = None, seed: int | None = None, create: bool = False,
             extra: Mapping[str, tuple[tuple[int, ...], str]] | None = None, attrs: Mapping[str, Any] | None = None,
             scenes: bool = False) -> Store:
        """Open a store; with ``create`` make it if absent. A given ``cfg``/``seed`` must match it.

        A store made here may hold ``extra`` per-attempt arrays beside :func:`fields` (name -> (shape,
        dtype), recorded in its attributes, so they are checked and written like the others) and
        further ``attrs`` (e.g. a relabelled store's ``provenance``). ``scenes`` makes a scene store
        (identified by :data:`SCENE_IDENTITY`); opening an existing store, its own kind is used."""
        zarr = _zarr()
        path = Path(path).resolve()
        if not (path / "zarr.json").is_file():
            if not create:
                raise StoreError(f"no expert store at {path}" + (": it is a file, and a store is a directory"
                                                                 if path.is_file() else ""))
            if cfg is None or seed is None:
                raise ValueError("creating a store needs cfg and seed")
            out_directory(path, "store directory", StoreError)  # a file in its place: told before any work
            if path.exists() and any(path.iterdir()):
                if (path / "zarr.json").is_file():  # made by another process a moment ago
                    return cls.open(path, cfg, seed)
                raise StoreError(f"{path} exists and is not an expert store; use a new --out")
            # built in a temporary directory and renamed into place: a store is complete or absent
            tmp = path.with_name(f".{path.name}.creating-{os.getpid()}")
            if tmp.exists():
                shutil.rmtree(tmp)
            group = zarr.open_group(str(tmp), mode="w")
            chunk = cfg.data.chunk
            extra = {k: (tuple(int(d) for d in shape), str(dtype)) for k, (shape, dtype) in (extra or {}).items()}
            clash = set(extra) & set(fields(cfg))
            if clash:
                raise ValueError(f"extra arrays {sorted(clash)} would replace the store's own")
            for name, (shape, dtype) in {**fields(cfg), **extra}.items():
                group.create_array(name, shape=(chunk,) + shape, chunks=(chunk,) + shape, dtype=dtype,
                                   fill_value=False if dtype == "bool" else 0)
            group.update_attributes({
                "format": FORMAT, "config": cfg.to_dict(), "fingerprint": cfg.fingerprint(identity(scenes)),
                **({"scenes": True} if scenes else {}),
                "seed": int(seed), "statuses": list(STATUSES), "cost_terms": ["time", "kappa", "state"],
                "committed": 0, "successes": 0, "every_chunk_written": True,  # see Store.commit
                **({"extra_fields": {k: [list(shape), dtype] for k, (shape, dtype) in extra.items()}} if extra else {}),
                **dict(attrs or {}),
            })
            path.parent.mkdir(parents=True, exist_ok=True)
            if not _place(tmp, path):  # another creator's store won the race: opened and checked as any other
                return cls.open(path, cfg, seed)
            return cls(path, zarr.open_group(str(path), mode="r+"), cfg, int(seed))
        try:
            group = zarr.open_group(str(path), mode="r+")
            attrs = dict(group.attrs)
        except Exception as e:
            raise StoreError(f"cannot read the expert store at {path}: {e}") from e
        missing = {"format", "config", "fingerprint", "seed", "committed", "successes"} - set(attrs)
        if missing:
            raise StoreError(f"{path} is not a complete jaxho expert store (no {sorted(missing)} in its attributes)")
        if attrs.get("format") != FORMAT:
            raise StoreError(f"{path} is not a jaxho expert store (format {attrs.get('format')!r})")
        try:
            stored_cfg = config_from_stored(attrs["config"], source=f"{path} (stored)")
        except (KeyError, ValueError, TypeError) as e:
            raise StoreError(f"the config stored in {path} is unreadable: {e}") from e
        if cfg is not None and cfg.fingerprint(identity(bool(attrs.get("scenes")))) != attrs["fingerprint"]:
            diff = _diff(stored_cfg.to_dict(), cfg.to_dict())
            raise StoreError(f"{path} was made with another config (differs in {diff}); "
                             "use a new --out or the store's own config")
        if seed is not None and int(seed) != int(attrs["seed"]):
            raise StoreError(f"{path} was made with seed {attrs['seed']}, not {seed}; use a new --out")
        store = cls(path, group, stored_cfg if cfg is None else cfg, int(attrs["seed"]))
        store._check()
        return store

    @property
    def spec(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """Every per-attempt array: :func:`fields` and the store's extra ones."""
        extra = self.group.attrs.get("extra_fields", {})
        return {**fields(self.cfg), **{k: (tuple(shape), dtype) for k, (shape, dtype) in extra.items()}}

    @property
    def is_scenes(self) -> bool:
        """Whether this is a scene store (obstacles per attempt; ``jaxho generate --scenes``)."""
        return bool(self.group.attrs.get("scenes", False))

    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    def _check(self) -> None:
        expected = self.spec
        missing = {n for n in expected if not (self.path / n / "zarr.json").is_file()}  # not listed: writer.lock is no array
        if missing:
            raise StoreError(f"expert store {self.path} lacks arrays {sorted(missing)}")
        for name, (shape, _) in expected.items():
            if tuple(self.group[name].shape[1:]) != shape:
                raise StoreError(f"array {name!r} in {self.path} has shape {self.group[name].shape}, "
                                 f"expected (attempts,) + {shape}")
        if self.committed > min(self.group[n].shape[0] for n in expected):
            raise StoreError(f"{self.path}: committed count {self.committed} exceeds the arrays' length")
        from .damage import missing_chunk

        gone = missing_chunk(self)
        if gone:
            raise StoreError(f"{self.path}: {gone}; the store is damaged (restore it from a copy, or generate a new one)")

    # ------------------------------------------------------------------ state
    @property
    def committed(self) -> int:
        return int(self.group.attrs["committed"])

    @property
    def successes(self) -> int:
        return int(self.group.attrs["successes"])

    # ------------------------------------------------------------------ writing
    def commit(self, records: list[Mapping[str, Any]]) -> None:
        """Append the records of attempts ``committed .. committed+len-1`` (in that order), then commit."""
        if not records:
            return
        start = self.committed
        idx = [int(r["task_index"]) for r in records]
        if idx != list(range(start, start + len(records))):
            raise ValueError(f"records must continue at attempt {start} without gaps, got {idx[:3]}...")
        stop = start + len(records)
        spec = self.spec
        cap = min(self.group[n].shape[0] for n in spec)
        if stop > cap:
            new_cap = max(stop, 2 * cap)
            new_cap = -(-new_cap // self.cfg.data.chunk) * self.cfg.data.chunk
            for name, (shape, _) in spec.items():
                if self.group[name].shape[0] < new_cap:
                    self.group[name].resize((new_cap,) + shape)
        zarr = _zarr()
        with zarr.config.set({"array.write_empty_chunks": True}):  # a chunk of zeros too: a missing one is damage
            for name, (shape, dtype) in spec.items():
                block = np.stack([np.asarray(r[name], dtype=dtype).reshape(shape) for r in records])
                self.group[name][start:stop] = block
        n_ok = sum(bool(r["success"]) for r in records)
        # the commit point: after it, the block is data. One write of the group's metadata for both counters
        # (``attrs.update`` would write it once per key, and a kill between the two left the counts apart)
        self.group.update_attributes({"committed": stop, "successes": self.successes + n_ok})

    def read(self, name: str) -> np.ndarray:
        from .damage import read_checked

        return read_checked(self, name)



def _place(tmp: Path, path: Path) -> bool:
    """Rename the new store ``tmp`` to ``path`` (absent or an empty directory); ``False`` (``tmp`` removed) where
    another process's store got there first. Anything else is a :class:`StoreError`; ``tmp`` never stays."""
    try:
        os.replace(tmp, path)  # atomic, over an empty directory but never over a store
        return True
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if e.errno in (errno.ENOTEMPTY, errno.EEXIST) and (path / "zarr.json").is_file():
            return False
        raise StoreError(f"cannot create the expert store at {path}: {e.strerror or e}") from None

def _diff(a: Mapping, b: Mapping, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += _diff(va, vb, f"{prefix}{k}.")
        elif json.dumps(va) != json.dumps(vb):
            out.append(f"{prefix}{k}")
    return out
