"""Eq (9)'s exchange: what every controller sees of its neighbours at a step, over which channel,
and the message ledger.

Two exchanges, one interface (:meth:`communicate`, :meth:`views`, :meth:`twin_moved`,
:meth:`ledger`), chosen once by :func:`make_exchange` from ``comm.channel.kind``:

- :class:`IdealExchange` (``ideal``, the paper's reading): in the sync part of every window the
  AUVs exchange measured positions over the planned links at every step, delivered at once;
  outside it AUV i sees its neighbours' twins.
- :class:`AcousticExchange` (``acoustic``): one shared TDMA medium
  (:class:`dtrepro.channel.Channel`: airtime, propagation and processing delay, loss, outages).
  AUV i keeps its own copy of each neighbour j, re-anchored only by the messages from j that i
  received (the measured position j sent, with its send time); between receptions a twin
  variant's copy moves as j's twin moves (the twin fills the gap), a no-twin variant's copy holds
  the last received position. Who transmits in a slot: with twins and periodic sync, the slots of
  the sync part; with event sync, an AUV whose own prediction (the copy its neighbours run)
  departs from its measurement by more than the threshold, or whose silence reaches the
  heartbeat; without twins, every AUV in every slot.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from dtrepro.barriers import FAR_AWAY_M, PairTracks, pair_barrier_view
from dtrepro.channel import TIME_EPS_S, Channel, EventTrigger, Receptions
from dtrepro.energy import EnergyModel, message_energy_J

if TYPE_CHECKING:
    from dtrepro.config import ChannelConfig

# ``setup`` below is a :class:`dtrepro.simulate.SimSetup` and ``variant`` a
# :class:`dtrepro.simulate.Variant` (not imported: the loop imports this module)


# --------------------------------------------------------------------------- the ideal channel
class IdealExchange:
    """Eq (9): what every controller sees of the swarm at a step, and the message ledger.

    In the sync part the AUVs exchange measured positions over the planned links (each directed
    message is a ledger row); otherwise AUV i sees its neighbours' twins. The twins see the
    measured positions in the sync part and each other otherwise; AUVs sense each other (measured
    positions, within the sensing radius), twins sense the twins. Under ``control.
    barrier.pair.kind: filtered`` the AUVs' pair terms read :class:`~dtrepro.barriers.PairTracks`
    (filtered relative positions) instead of the raw sensed positions.
    """

    def __init__(self, setup, n_sync_steps: int) -> None:
        links = np.asarray(setup.links, dtype=int).reshape(-1, 2)
        self.links = links
        self.directed = np.concatenate([links, links[:, ::-1]])  # (2E, 2) src, dst
        self.own_position = setup.own_position
        self.sensing_radius_m = setup.sensing_radius_m
        n = setup.start_states.shape[0]
        filtered = setup.pair_tracks.filtered
        self.tracks = PairTracks(setup.pair_tracks, n, setup.dt_s) if filtered else None
        self._src, self._dst = self.directed[:, 0].copy(), self.directed[:, 1].copy()
        self._sync_times: list[float] = []
        self._distance = np.empty((n_sync_steps, self.directed.shape[0]))

    def communicate(
        self, t: float, meas: np.ndarray, x_true: np.ndarray, in_sync: bool,
        estimate: np.ndarray | None = None,
    ) -> None:
        """A step's messages: in the sync part, every planned link in both directions (``meas``
        the measured states, ``x_true`` the true ones: the distances sound travels; ``estimate``
        the twins' states, when there are twins)."""
        if in_sync:
            self.send(t, x_true)

    def twin_moved(self, before: np.ndarray, after: np.ndarray) -> None:
        """Nothing to follow: on the ideal channel a view is the twin itself."""

    def info(self) -> dict:
        """What the result records of the channel (nothing on the ideal one)."""
        return {}

    def send(self, t: float, x: np.ndarray) -> None:
        """One sync step's messages: every planned link, both directions (true distance)."""
        if not self.directed.size:
            return
        diff = x[self._src, :3] - x[self._dst, :3]
        self._distance[len(self._sync_times)] = np.linalg.norm(diff, axis=1)
        self._sync_times.append(t)

    def views(
        self,
        meas: np.ndarray,
        twin_state: np.ndarray | None,
        in_sync: bool,
        own_twin_m: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Controllers' own states (M, 8), views (M, N, 3) and sensed AUVs (M, N, 3), M = N AUVs
        then (with twins) N twins. ``own_twin_m`` (N, 3): p̂_i, AUV i's own twin position
        (:class:`~dtrepro.twin.OwnPosition`; the virtual twin's when None)."""
        n = meas.shape[0]
        own = meas
        if in_sync or twin_state is None:
            view_pos = meas[:, :3]
        else:
            view_pos = twin_state[:, :3]
            if self.own_position == "twin":
                own = meas.copy()
                own[:, :3] = twin_state[:, :3] if own_twin_m is None else own_twin_m
        view = np.repeat(view_pos[None, :, :], n, axis=0)  # (i, j): j as i sees it
        sensed = self._sensed(meas[:, :3], own[:, :3])
        if twin_state is None:
            return own, view, sensed
        twin_view_pos = meas[:, :3] if in_sync else twin_state[:, :3]
        twin_view = np.repeat(twin_view_pos[None, :, :], n, axis=0)
        return _with_twins(own, view, sensed, twin_state, twin_view)

    def _sensed(self, sensed_m: np.ndarray, own_m: np.ndarray) -> np.ndarray:
        """(N, N, 3) what the AUVs' pair terms read: the raw sensed positions, or each neighbour
        at own_i − d̂_ij from the filtered relative position (tracks advance one step)."""
        if self.tracks is None:
            return _sensed_positions(sensed_m, self.sensing_radius_m)
        dist = np.linalg.norm(sensed_m[:, None, :] - sensed_m[None, :, :], axis=-1)
        in_range = dist <= self.sensing_radius_m
        relative = self.tracks.update(sensed_m, in_range)
        return pair_barrier_view(own_m, relative, in_range)

    def ledger(self, message_bits: float, energy: EnergyModel) -> dict[str, np.ndarray]:
        """The :class:`SimResult` ledger fields: one row per directed message, in send order."""
        steps, per_step = len(self._sync_times), self.directed.shape[0]
        distance = self._distance[:steps].reshape(-1) if per_step else np.empty(0)
        m = distance.size
        return {
            "ledger_t": np.repeat(np.asarray(self._sync_times, dtype=float), per_step),
            "ledger_src": np.tile(self.directed[:, 0], steps),
            "ledger_dst": np.tile(self.directed[:, 1], steps),
            "ledger_bits": np.full(m, float(message_bits)),
            "ledger_distance_m": distance,
            "ledger_energy_J": message_energy_J(message_bits, distance, energy),
        }


def _with_twins(own, view, sensed, twin_state, twin_view):
    """The AUVs' (own, views, sensed) stacked over the twins': each twin sees itself at its own
    state in ``twin_view`` (changed in place) and senses the other twins."""
    n = twin_state.shape[0]
    idx = np.arange(n)
    twin_view[idx, idx] = twin_state[:, :3]
    twin_sensed = np.repeat(twin_state[None, :, :3], n, axis=0)
    return (
        np.concatenate([own, twin_state]),
        np.concatenate([view, twin_view]),
        np.concatenate([sensed, twin_sensed]),
    )


def _sensed_positions(positions: np.ndarray, sensing_radius_m: float) -> np.ndarray:
    """(N, N, 3): AUV j as sensed by AUV i (its measured position); out of range → far away."""
    n = positions.shape[0]
    seen = np.repeat(positions[None, :, :], n, axis=0)  # np.broadcast_to costs ~8 µs a call
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    far = d > sensing_radius_m
    seen[far] = FAR_AWAY_M
    idx = np.arange(n)
    seen[idx, idx] = positions
    return seen


# --------------------------------------------------------------------------- the acoustic channel
def sync_part_s(
    channel: ChannelConfig, n_auv: int, message_bits: float, bit_rate_bps: float, sync_s: float
) -> float:
    """The sync part of each window (s) on ``channel``: ``sync_s`` on the ideal channel; on the
    acoustic one, ``periodic_sync_part: full_rounds`` gives max(1, floor(sync_s / round)) full
    TDMA rounds, ``slot_starts`` keeps ``sync_s`` (the slots that start inside it transmit)."""
    if channel.kind == "ideal" or channel.periodic_sync_part == "slot_starts":
        return sync_s
    round_s = channel.round_s(n_auv, message_bits, bit_rate_bps)
    return max(1, math.floor(sync_s / round_s + 1e-9)) * round_s


class AcousticExchange(IdealExchange):
    """Eq (9) over the acoustic channel (module docstring). Sensing (the barriers' pair terms)
    is as on the ideal channel: it is local, not a message."""

    def __init__(self, setup, variant, rng: np.random.Generator) -> None:
        super().__init__(setup, 0)
        n = setup.start_states.shape[0]
        degree = np.zeros(n, dtype=int)
        np.add.at(degree, self.links.reshape(-1), 1)
        self.channel = Channel(
            setup.channel, n, setup.message_bits, setup.bit_rate_bps, setup.energy, rng,
            int(degree.max()) if degree.size else 0,
        )
        self.neighbours = [self.directed[self.directed[:, 0] == i, 1] for i in range(n)]
        self.twins = variant.twins
        self.periodic = setup.sync.kind == "periodic" or not variant.twins
        self.windowed = variant.windowed and self.periodic
        self.window_s, self.dt_s = setup.window_s, setup.dt_s
        cfg, slot = setup.channel, self.channel.tdma.slot_s
        if cfg.periodic_sync_part == "full_rounds":
            self.slots_per_window = int(round(setup.sync_s / slot)) if self.windowed else 0
        else:
            self.slots_per_window = int(math.ceil(setup.sync_s / slot - 1e-9))
        self.trigger = None if self.periodic else EventTrigger(setup.sync, n)
        start = np.asarray(setup.start_states[:, :3], dtype=float)
        # AUV i's copy of j: the anchor (received position), its send time and the twin
        # displacement of j at that time; the starting positions are known to all at t = 0
        self.anchor_m = np.repeat(start[None], n, axis=0)
        self.anchor_t = np.full((n, n), -np.inf)  # any message is newer than the start
        self.anchor_twin_m = np.zeros((n, n, 3))
        self.twin_displacement_m = np.zeros((n, 3))  # D_j: j's twin's motion (no corrections)
        self.own_anchor_m, self.own_anchor_twin_m = start.copy(), np.zeros((n, 3))
        self._payload: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}
        self.stale_age_s = cfg.stale_age_s
        self.payload = cfg.payload

    # -- what AUV j predicts of itself (the copy its neighbours run)
    def own_prediction(self) -> np.ndarray:
        """(N, 3) sender-side prediction: the last sent position moved as the twin moved since."""
        return self.own_anchor_m + self.twin_displacement_m - self.own_anchor_twin_m

    def copies(self) -> np.ndarray:
        """(N, N, 3): AUV i's copy of AUV j."""
        d = self.twin_displacement_m[None, :, :] - self.anchor_twin_m
        return self.anchor_m + d

    def communicate(self, t, meas, x_true, in_sync, estimate=None) -> None:
        """Receive what arrived by ``t``, then transmit in the slots that start in [t, t + dt):
        the payload is the sender's twin state (``payload: twin_estimate``, with twins) or its
        measured position."""
        sent = meas if estimate is None or self.payload == "measured" else estimate
        self._receive(self.channel.arrivals(t))
        tdma = self.channel.tdma
        origin = 0.0
        if self.windowed:  # each window's sync part starts with AUV 1's slot
            origin = math.floor((t + TIME_EPS_S) / self.window_s) * self.window_s
        owners, starts = tdma.starts_in(t, t + self.dt_s, origin)
        for auv, ts in zip(owners.tolist(), starts.tolist(), strict=True):
            if self.windowed and round((ts - origin) / tdma.slot_s) >= self.slots_per_window:
                continue
            if self.trigger is not None:
                due = self.trigger.due(ts, meas[:, :3], self.own_prediction())[auv]
                if not due:
                    continue
                self.trigger.sent(ts, auv)
            self.own_anchor_m[auv] = sent[auv, :3]
            self.own_anchor_twin_m[auv] = self.twin_displacement_m[auv]
            payload = (sent[auv, :3].copy(), self.twin_displacement_m[auv].copy())
            self._payload[(auv, round(ts, 9))] = payload
            self.channel.broadcast(ts, auv, x_true[:, :3], self.neighbours[auv])

    def info(self) -> dict:
        """The channel's labels and the age past which information is stale (for the metrics)."""
        sync = "periodic" if self.trigger is None else "event"
        return {"channel": "acoustic", "sync": sync, "stale_age_s": self.stale_age_s,
                "tdma_round_s": self.channel.tdma.round_s}

    def _receive(self, rows: Receptions) -> None:
        for src, dst, ts in zip(
            rows.src.tolist(), rows.dst.tolist(), rows.t_send_s.tolist(), strict=True
        ):
            if ts < self.anchor_t[dst, src]:  # an older message than the one held
                continue
            position, twin = self._payload[(src, round(ts, 9))]
            self.anchor_m[dst, src], self.anchor_twin_m[dst, src] = position, twin
            self.anchor_t[dst, src] = ts

    def twin_moved(self, before: np.ndarray, after: np.ndarray) -> None:
        """Follow the twins' motion over a step (their dynamics, not their sync corrections)."""
        if self.twins:
            self.twin_displacement_m += after[:, :3] - before[:, :3]

    def views(self, meas, twin_state, in_sync, own_twin_m=None):
        """As :meth:`IdealExchange.views`, with AUV i's neighbours its copies (twins see the same
        copies, with their own state for themselves)."""
        n = meas.shape[0]
        own = meas
        if twin_state is not None and not in_sync and self.own_position == "twin":
            own = meas.copy()
            own[:, :3] = twin_state[:, :3] if own_twin_m is None else own_twin_m
        view = self.copies()
        idx = np.arange(n)
        view[idx, idx] = own[:, :3]
        sensed = self._sensed(meas[:, :3], own[:, :3])
        if twin_state is None:
            return own, view, sensed
        return _with_twins(own, view, sensed, twin_state, view.copy())

    def ledger(self, message_bits: float, energy: EnergyModel) -> dict[str, np.ndarray]:
        """Every attempted reception (lost ones included), in send order, with ``delivered``,
        ``delay_s`` (NaN when lost) and ``stale`` (the receiver's information on the source was
        older than ``stale_age_s`` when this message arrived)."""
        rows = self.channel.log()
        cols = rows.ledger()
        return {
            "ledger_t": cols["t"],
            "ledger_src": cols["src"],
            "ledger_dst": cols["dst"],
            "ledger_bits": cols["bits"],
            "ledger_distance_m": cols["distance_m"],
            "ledger_energy_J": cols["energy_J"],
            "ledger_delivered": cols["delivered"],
            "ledger_delay_s": cols["delay_s"],
            "ledger_stale": stale_receptions(rows, self.stale_age_s),
        }


def stale_receptions(rows: Receptions, stale_age_s: float) -> np.ndarray:
    """(L,) 1 where a delivered row found its receiver's newest information on the source older
    than ``stale_age_s`` at its arrival (from t = 0, when the starting positions are known)."""
    stale = np.zeros(len(rows), dtype=int)
    for i, j in set(zip(rows.dst.tolist(), rows.src.tolist(), strict=True)):
        sel = np.flatnonzero(rows.delivered & (rows.dst == i) & (rows.src == j))
        sel = sel[np.argsort(rows.t_arrival_s[sel], kind="stable")]
        newest = np.maximum.accumulate(np.concatenate([[0.0], rows.t_send_s[sel]]))[:-1]
        stale[sel] = (rows.t_arrival_s[sel] - newest > stale_age_s).astype(int)
    return stale


def make_exchange(setup, variant, n_sync_steps: int, rng: np.random.Generator) -> IdealExchange:
    """The exchange of ``comm.channel.kind``. The acoustic channel draws from a child of ``rng``
    spawned after the sensors' (so the sensor noise does not move); the ideal channel draws
    nothing and spawns nothing."""
    if setup.channel.kind == "ideal":
        return IdealExchange(setup, n_sync_steps)
    (channel_rng,) = rng.spawn(1)
    return AcousticExchange(setup, variant, channel_rng)
