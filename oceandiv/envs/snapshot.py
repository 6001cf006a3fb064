"""Full-state snapshots of a batched env: what exact resume and shared-start rollouts restore.

An env lists its dynamic per-env state: its own tensor attributes (``_STATE_ATTRS``) and, per
component (random streams, ocean, autopilot, ...), the tensor attributes that change while it runs
(``_COMPONENT_STATE``). Constants (gains, spectra tables) are left out on purpose: they are rebuilt
from the config, and :func:`~oceandiv.envs.data_collection.repeat_snapshot` must not tile them.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from oceandiv.physics.remus100 import VehicleState

__all__ = ["SnapshotMixin"]


class SnapshotMixin:
    """``snapshot()`` / ``restore()`` for an env with ``n_envs``, ``device``, ``vehicles``
    (:class:`~oceandiv.physics.remus100.VehicleState` ``[n_envs, n_auv]``), ``loop`` (a
    :class:`~oceandiv.simulation.ClosedLoop`), ``_STATE_ATTRS``, ``_COMPONENT_STATE`` and
    ``_components()``. Subclasses add parts with ``_snapshot_extra`` / ``_restore_extra``.

    ``_DERIVED_STREAMS`` names the env's random streams besides its task stream ``rng`` (positioning
    noise, sea), each with the function of the task streams' seeds that seeds it: they restart with
    the task stream (:meth:`_reseed_derived`), and a snapshot from before one existed restores it
    derived from the task stream's seed, restarted (the continuation then draws other numbers there
    than the code that wrote the snapshot). A component with a ``restored()`` method has it called
    once its state is set, to rebuild what derives from that state."""

    _STATE_ATTRS: tuple[str, ...] = ()
    _COMPONENT_STATE: dict[str, tuple[str, ...]] = {}
    _DERIVED_STREAMS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {}

    def _streams(self) -> dict:
        """The task stream ``rng`` and the derived streams, by attribute name."""
        return {"rng": self.rng, **{name: getattr(self, name) for name in self._DERIVED_STREAMS}}

    def _reseed_derived(self, mask: torch.Tensor | None = None) -> None:
        """Restart the derived streams of the envs in ``mask`` (all if None) from the task streams' seeds."""
        for name, seeds in self._DERIVED_STREAMS.items():
            getattr(self, name).reseed(seeds(self.rng.seed), mask=mask)

    def _components(self) -> dict:
        raise NotImplementedError

    def _snapshot_extra(self) -> dict:
        return {}

    def _restore_extra(self, snap: TensorDictBase) -> None:
        pass

    def _restore_missing_component(self, name: str, obj, snap: TensorDictBase) -> None:
        if name in self._DERIVED_STREAMS:
            obj.seed = self._DERIVED_STREAMS[name](snap["rng", "seed"])
            obj.counter = torch.zeros_like(snap["rng", "counter"])
            return
        raise KeyError(f"snapshot has no part {name!r}; it holds {sorted(snap.keys())}")

    def snapshot(self) -> TensorDict:
        """The env's full dynamic state as a TensorDict ``[n_envs]`` (cloned)."""
        out = {k: getattr(self, k) for k in self._STATE_ATTRS}
        out["vehicles"] = {"eta": self.vehicles.eta, "nu": self.vehicles.nu, "actuators": self.vehicles.actuators}
        out.update(self._snapshot_extra())
        for name, obj in self._components().items():
            out[name] = {k: getattr(obj, k) for k in self._COMPONENT_STATE[name]
                         if isinstance(getattr(obj, k, None), torch.Tensor)}
        return TensorDict(out, batch_size=[self.n_envs], device=self.device).clone()

    def restore(self, snap: TensorDictBase) -> None:
        """Load a state written by :meth:`snapshot` (same config, same ``n_envs``)."""
        if tuple(snap.batch_size) != (self.n_envs,):
            raise ValueError(f"snapshot has batch size {list(snap.batch_size)}, env has [{self.n_envs}]; "
                             "use repeat_snapshot() to tile one env's state")
        snap = snap.to(self.device).clone()  # a snapshot saved on another device loads here
        for k in self._STATE_ATTRS:
            setattr(self, k, snap[k])
        v = snap["vehicles"]
        self.vehicles = VehicleState(v["eta"], v["nu"], v["actuators"])
        self._restore_extra(snap)
        for name, obj in self._components().items():
            if name not in snap.keys():
                self._restore_missing_component(name, obj, snap)
                continue
            for k, val in snap[name].items():
                setattr(obj, k, val)
            missing = [k for k in self._COMPONENT_STATE[name] if k not in snap[name].keys()]
            if missing and hasattr(obj, "restore_missing"):  # a snapshot from before the part existed
                obj.restore_missing(missing)
            if hasattr(obj, "restored"):
                obj.restored()
        self._started = True  # a snapshot is of running episodes: the next reset starts new ones

