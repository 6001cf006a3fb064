"""Full-state snapshots of a batched env: what exact resume and shared-start rollouts restore.

An env lists its dynamic per-env state: its own tensor attributes (``_STATE_ATTRS``) and, per
component (random streams, ocean, autopilot, ...), the tensor attributes that change while it runs
(``_COMPONENT_STATE``). Constants (gains, spectra tables) are left out on purpose: they are rebuilt
from the config, and :func:`~oceandiv.envs.data_collection.repeat_snapshot` must not tile them.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from oceandiv.physics.remus100 import VehicleState

__all__ = ["SnapshotMixin"]


class SnapshotMixin:
    """``snapshot()`` / ``restore()`` for an env with ``n_envs``, ``device``, ``vehicles``
    (:class:`~oceandiv.physics.remus100.VehicleState` ``[n_envs, n_auv]``), ``loop`` (a
    :class:`~oceandiv.simulation.ClosedLoop`), ``_STATE_ATTRS``, ``_COMPONENT_STATE`` and
    ``_components()``. Subclasses add parts with ``_snapshot_extra`` / ``_restore_extra``."""

    _STATE_ATTRS: tuple[str, ...] = ()
    _COMPONENT_STATE: dict[str, tuple[str, ...]] = {}

    def _components(self) -> dict:
        raise NotImplementedError

    def _snapshot_extra(self) -> dict:
        return {}

    def _restore_extra(self, snap: TensorDictBase) -> None:
        pass

    def _restore_missing_component(self, name: str, obj, snap: TensorDictBase) -> None:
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
        snap = snap.clone()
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
        if self.loop.ocean.sea.has_waves:
            self.loop.ocean.waves._pack()  # the orbital-velocity constants derive from the components
        self._started = True  # a snapshot is of running episodes: the next reset starts new ones

