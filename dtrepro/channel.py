"""The acoustic medium eq (9) exchanges over: TDMA timing, delay, loss, outages, energy, age.

Pure and seeded: every draw comes from the :class:`numpy.random.Generator` a :class:`Channel` is
given. The channel knows nothing of twins or controllers: given who sends what when, it says who
receives it when, and what it cost.

- :func:`airtime_s`, :func:`slot_s`, :func:`tdma_round_s` and :class:`TdmaSchedule`: one slot per
  AUV per round, a slot = airtime (bits / bit rate) + guard time + the largest propagation delay
  (``max_range_m`` / sound speed); which AUV owns the medium at t.
- :class:`Channel`: ``broadcast(t, sender, positions, receivers)`` → one :class:`Receptions` row
  per receiver (send and arrival time, distance, bits, delivered, energy); ``arrivals(t)`` → the
  delivered rows that have arrived by t; ``log()`` → every row (the ledger, lost rows included).
- Energy (E_total of :mod:`dtrepro.energy`, 2 m E_elec + m T_b C H e^{P(f̄) l}, read as one
  electronics term m E_elec at each end plus the sender's amplifier term): under
  ``energy_per: broadcast`` one transmission per slot costs the sender's electronics term and its
  amplifier term at its farthest planned receiver, and each planned receiver its electronics
  term; each row carries its receiver's term plus an equal share of the sender's, so a broadcast
  to one receiver costs E_total(m, l). Under ``unicast`` (and on the ideal channel) every row is
  its own message, E_total(m, l_ij). Lost rows cost the same as delivered ones.
- :func:`event_due` and :class:`EventTrigger`: sender-side event-triggered sync.
- :func:`information_age` and :func:`age_summary`: age of information per receiver and source.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from dtrepro.config.channel import (
    AcousticChannel,
    BernoulliLoss,
    EventSync,
    GilbertElliottLoss,
    IdealChannel,
    RangeLoss,
)
from dtrepro.energy import EnergyModel, message_energy_J

TIME_EPS_S = 1e-9
"""Two instants closer than this (s) are the same instant (slot boundaries, heartbeats)."""


# --------------------------------------------------------------------------- energy terms
def energy_terms_J(
    bits: float | np.ndarray, distance_m: float | np.ndarray, model: EnergyModel
) -> tuple[np.ndarray, np.ndarray]:
    """The two terms of E_total(m, l): electronics at one end m E_elec, amplifier m T_b C H e^{Pl}.

    Computed through :func:`dtrepro.energy.message_energy_J` (the amplifier term is E_total with
    E_elec = 0; one end's electronics term is half the rest), so the formula has one home.
    """
    total = message_energy_J(bits, distance_m, model)
    amplifier = message_energy_J(bits, distance_m, dataclasses.replace(model, E_elec_J_per_bit=0.0))
    return 0.5 * (total - amplifier), amplifier


# --------------------------------------------------------------------------- TDMA
def airtime_s(message_bits: float, bit_rate_bps: float) -> float:
    """Time one message occupies the medium: bits / bit rate (s)."""
    return float(message_bits) / float(bit_rate_bps)


def slot_s(
    cfg: AcousticChannel, message_bits: float, bit_rate_bps: float, messages_per_slot: int
) -> float:
    """One TDMA slot (s): :meth:`~dtrepro.config.AcousticChannel.slot_s`."""
    return cfg.slot_s(message_bits, bit_rate_bps, messages_per_slot)


def tdma_round_s(
    n_auv: int, cfg: AcousticChannel, message_bits: float, bit_rate_bps: float
) -> float:
    """One TDMA round (s): one broadcast slot per AUV, ``n_auv * slot_s``.

    With Table 1's 10^3 bps and 256-bit messages, a 0.01 s guard and 100 m of range, four AUVs
    need 4 × (0.256 + 0.01 + 0.0667) = 1.33 s.
    """
    return cfg.round_s(n_auv, message_bits, bit_rate_bps)


@dataclass(frozen=True)
class TdmaSchedule:
    """Slots of ``slot_s`` seconds owned in turn by AUVs 0, 1, …, n_auv − 1, repeating from the
    origin (s) each call is given (0 for one endless frame, a window's start to restart there)."""

    n_auv: int
    slot_s: float

    @property
    def round_s(self) -> float:
        return self.n_auv * self.slot_s

    def owner(self, t_s: float | np.ndarray, origin_s: float) -> np.ndarray:
        """Index of the AUV whose slot contains t (0-based)."""
        k = np.floor((np.asarray(t_s, dtype=float) - origin_s) / self.slot_s + TIME_EPS_S)
        return np.mod(k.astype(int), self.n_auv)

    def starts_in(self, t0_s: float, t1_s: float, origin_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Slots that begin in [t0, t1): (owner AUV indices, start times in s), in time order."""
        first = np.ceil((t0_s - origin_s) / self.slot_s - TIME_EPS_S)
        last = np.ceil((t1_s - origin_s) / self.slot_s - TIME_EPS_S)
        k = np.arange(max(first, 0), max(last, 0), dtype=int)
        return np.mod(k, self.n_auv), origin_s + k * self.slot_s


# --------------------------------------------------------------------------- receptions
@dataclass(frozen=True)
class Receptions:
    """Rows of (message, receiver): times in s, AUV indices 0-based, energy in J."""

    t_send_s: np.ndarray
    t_arrival_s: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    distance_m: np.ndarray
    bits: np.ndarray
    delivered: np.ndarray
    energy_J: np.ndarray

    def __len__(self) -> int:
        return int(self.t_send_s.size)

    @classmethod
    def empty(cls) -> Receptions:
        f, i = np.empty(0), np.empty(0, dtype=int)
        return cls(f, f, i, i, f, f, np.empty(0, dtype=bool), f)

    @classmethod
    def concat(cls, parts: list[Receptions]) -> Receptions:
        if not parts:
            return cls.empty()
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})

    def select(self, mask: np.ndarray) -> Receptions:
        return Receptions(**{f.name: getattr(self, f.name)[mask] for f in dataclasses.fields(self)})

    def ledger(self) -> dict[str, np.ndarray]:
        """Ledger columns (``t``, ``src``, ``dst``, ``bits``, ``distance_m``, ``energy_J`` of
        :data:`dtrepro.energy.LEDGER_COLUMNS`, plus ``delivered`` 1/0 and ``delay_s``, NaN when
        lost); ``t`` is the send time, AUVs stay 0-based as in the simulator's ledger."""
        delay = np.where(self.delivered, self.t_arrival_s - self.t_send_s, np.nan)
        return {
            "t": self.t_send_s,
            "src": self.src,
            "dst": self.dst,
            "bits": self.bits,
            "distance_m": self.distance_m,
            "energy_J": self.energy_J,
            "delivered": self.delivered.astype(int),
            "delay_s": delay,
        }


_NOTHING = Receptions.empty()


# --------------------------------------------------------------------------- loss
class _GilbertElliott:
    """One two-state chain per directed link, advanced to the step of each message (closed form
    of the n-step chain: P(bad after n | s) = π + (1{s bad} − π) λ^n, λ = 1 − p_gb − p_bg)."""

    def __init__(self, cfg: GilbertElliottLoss, n_auv: int) -> None:
        self.cfg = cfg
        self.bad = np.zeros((n_auv, n_auv), dtype=bool)
        self.step = np.full((n_auv, n_auv), -1, dtype=np.int64)  # -1: not yet drawn

    def lost(self, t_s: float, src: int, dst: np.ndarray, u_state: np.ndarray, u_loss: np.ndarray):
        cfg, pi = self.cfg, self.cfg.bad_share
        lam = 1.0 - cfg.p_good_to_bad_per_step - cfg.p_bad_to_good_per_step
        step = int(np.floor(t_s / cfg.step_s + TIME_EPS_S))
        last, bad = self.step[src, dst], self.bad[src, dst]
        n = step - last
        p_bad = np.where(last < 0, pi, pi + (bad - pi) * lam ** np.maximum(n, 0).astype(float))
        bad = np.where(n > 0, u_state < p_bad, bad)
        self.bad[src, dst], self.step[src, dst] = bad, step
        return u_loss < np.where(bad, cfg.loss_bad, cfg.loss_good)


def _delivery_ratio(cfg: RangeLoss, distance_m: np.ndarray) -> np.ndarray:
    """The range table interpolated linearly; the end ratios hold outside it."""
    return np.interp(distance_m, cfg.distances_m, cfg.delivery_ratios)


# --------------------------------------------------------------------------- outages
@dataclass(frozen=True)
class _Outages:
    """Outage intervals [t0, t1) as arrays: per AUV (0-based) and per undirected link."""

    auv: np.ndarray  # (A,) int
    auv_t: np.ndarray  # (A, 2)
    link: np.ndarray  # (L, 2) int
    link_t: np.ndarray  # (L, 2)

    @classmethod
    def from_config(cls, cfg: AcousticChannel) -> _Outages:
        auvs = [o for o in cfg.outages if o.auv is not None]
        links = [o for o in cfg.outages if o.link is not None]
        return cls(
            np.array([o.auv - 1 for o in auvs], dtype=int),
            np.array([[o.t0_s, o.t1_s] for o in auvs], dtype=float).reshape(-1, 2),
            np.array([[o.link[0] - 1, o.link[1] - 1] for o in links], dtype=int).reshape(-1, 2),
            np.array([[o.t0_s, o.t1_s] for o in links], dtype=float).reshape(-1, 2),
        )

    def auv_silent(self, t_s: float, auvs: np.ndarray) -> np.ndarray:
        """(len(auvs),) whether each AUV is silenced at t."""
        on = (self.auv_t[:, 0] <= t_s) & (t_s < self.auv_t[:, 1])
        return np.isin(auvs, self.auv[on])

    def link_silent(self, t_s: float, src: int, dst: np.ndarray) -> np.ndarray:
        """(len(dst),) whether link (src, dst_k) is silenced at t (either direction)."""
        on = (self.link_t[:, 0] <= t_s) & (t_s < self.link_t[:, 1])
        a, b = self.link[on, 0], self.link[on, 1]
        hit = ((a[None, :] == src) & (b[None, :] == dst[:, None])) | (
            (b[None, :] == src) & (a[None, :] == dst[:, None])
        )
        return hit.any(axis=1)


# --------------------------------------------------------------------------- the channel
@dataclass
class Channel:
    """The medium of one run.

    Parameters
    ----------
    cfg : the ``comm.channel`` section (ideal or acoustic).
    n_auv : number of AUVs.
    message_bits : bits of one message (``comm.message_bits``).
    bit_rate_bps : the channel's bit rate (``energy.bit_rate_bps``, Table 1's 10^3 bps).
    energy : the E_total model of the run.
    rng : this run's channel generator (loss, jitter and Gilbert–Elliott draws).
    max_degree : the largest number of planned neighbours (slots under ``energy_per: unicast``
        carry one message per neighbour).
    """

    cfg: IdealChannel | AcousticChannel
    n_auv: int
    message_bits: float
    bit_rate_bps: float
    energy: EnergyModel
    rng: np.random.Generator
    max_degree: int
    _pending: list[Receptions] = field(default_factory=list, init=False, repr=False)
    _log: list[Receptions] = field(default_factory=list, init=False, repr=False)
    _busy_until_s: float = field(default=-np.inf, init=False, repr=False)
    _next_arrival_s: float = field(default=np.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        acoustic = isinstance(self.cfg, AcousticChannel)
        self._outages = _Outages.from_config(self.cfg) if acoustic else None
        loss = self.cfg.loss if acoustic else None
        ge = isinstance(loss, GilbertElliottLoss)
        self._ge = _GilbertElliott(loss, self.n_auv) if ge else None
        self.tdma = None
        if acoustic:
            per_slot = max(self.max_degree, 1) if self.cfg.energy_per == "unicast" else 1
            slot = slot_s(self.cfg, self.message_bits, self.bit_rate_bps, per_slot)
            self.tdma = TdmaSchedule(self.n_auv, slot)

    def broadcast(
        self, t_s: float, sender: int, positions_m: np.ndarray, receivers: np.ndarray
    ) -> Receptions:
        """AUV ``sender`` (0-based) transmits its message at ``t_s`` to its planned ``receivers``.

        ``positions_m`` (N, 3) are the true positions at t (the distances the sound travels).
        Returns one row per receiver (lost ones included) and logs them; a silenced sender sends
        nothing (no rows). Raises ValueError if the medium is still busy with an earlier slot.
        """
        dst = np.asarray(receivers, dtype=int).reshape(-1)
        d = np.linalg.norm(positions_m[dst, :3] - positions_m[sender, :3], axis=1)
        m = np.full(dst.size, float(self.message_bits))
        sent, src = np.full(dst.size, float(t_s)), np.full(dst.size, sender)
        if self.tdma is None:  # ideal: at once, no loss, one E_total message per link
            delivered = np.ones(dst.size, dtype=bool)
            energy = message_energy_J(m, d, self.energy)
            return self._keep(Receptions(sent, sent, src, dst, d, m, delivered, energy))
        if t_s < self._busy_until_s - TIME_EPS_S:
            raise ValueError(
                f"AUV {sender + 1} transmits at t = {t_s:.4f} s while the medium is busy until "
                f"{self._busy_until_s:.4f} s (one TDMA slot is {self.tdma.slot_s:.4f} s)"
            )
        u = self.rng.random((3, dst.size))  # loss, chain state, jitter: a fixed count per row
        if dst.size == 0 or self._outages.auv_silent(t_s, np.array([sender]))[0]:
            return Receptions.empty()
        self._busy_until_s = t_s + self.tdma.slot_s
        arrival = self._arrival_s(t_s, d, u[2])
        delivered = ~self._lost(t_s, sender, dst, d, u[0], u[1])
        energy = self._energy_J(m, d)
        return self._keep(Receptions(sent, arrival, src, dst, d, m, delivered, energy))

    def _arrival_s(self, t_s: float, d: np.ndarray, u_jitter: np.ndarray) -> np.ndarray:
        """Send time + the message's airtime (its turn in the slot under unicast) + d / c +
        processing delay + jitter (uniform on [0, jitter_s]) + extra delay."""
        cfg, air = self.cfg, airtime_s(self.message_bits, self.bit_rate_bps)
        turn = np.arange(d.size) + 1 if cfg.energy_per == "unicast" else np.ones(d.size)
        delay = d / cfg.sound_speed_mps + cfg.processing_delay_s + cfg.extra_delay_s
        return t_s + turn * air + delay + cfg.jitter_s * u_jitter

    def _lost(self, t_s, sender, dst, d, u_loss, u_state) -> np.ndarray:
        """Per receiver: silenced (outage of the receiver or the link), beyond ``max_range_m``, or
        lost by the loss model."""
        loss = self.cfg.loss
        out = self._outages.auv_silent(t_s, dst) | self._outages.link_silent(t_s, sender, dst)
        out |= d > self.cfg.max_range_m
        if isinstance(loss, BernoulliLoss):
            out |= u_loss < loss.p
        elif isinstance(loss, RangeLoss):
            out |= u_loss >= _delivery_ratio(loss, d)
        elif self._ge is not None:
            out |= self._ge.lost(t_s, sender, dst, u_state, u_loss)
        return out

    def _energy_J(self, m: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Each row's energy (module docstring): unicast E_total(m, l); broadcast the receiver's
        electronics term plus an equal share of the sender's terms at the farthest receiver."""
        if self.cfg.energy_per == "unicast":
            return message_energy_J(m, d, self.energy)
        electronics, amplifier = energy_terms_J(m[:1], d.max(keepdims=True), self.energy)
        rx, _ = energy_terms_J(m, d, self.energy)
        return rx + (electronics + amplifier) / d.size

    def _keep(self, out: Receptions) -> Receptions:
        self._log.append(out)
        delivered = out.select(out.delivered)
        self._pending.append(delivered)
        if len(delivered):
            self._next_arrival_s = min(self._next_arrival_s, float(delivered.t_arrival_s.min()))
        return out

    def arrivals(self, t_s: float) -> Receptions:
        """Delivered rows that arrived by ``t_s`` and were not returned before, by arrival time."""
        if t_s + TIME_EPS_S < self._next_arrival_s:
            return _NOTHING  # nothing due (the common case between slots)
        pending = Receptions.concat(self._pending)
        due = pending.t_arrival_s <= t_s + TIME_EPS_S
        left = pending.select(~due)
        self._pending = [left]
        self._next_arrival_s = float(left.t_arrival_s.min()) if len(left) else np.inf
        now = pending.select(due)
        return now.select(np.argsort(now.t_arrival_s, kind="stable"))

    def log(self) -> Receptions:
        """Every row so far, in send order (the ledger, lost messages included)."""
        return Receptions.concat(self._log)


# --------------------------------------------------------------------------- event trigger
def event_due(
    t_s: float, error_m: np.ndarray, last_send_s: np.ndarray, cfg: EventSync
) -> np.ndarray:
    """Sender-side trigger (N,): the prediction error ‖measured − predicted‖ exceeds
    ``threshold_m`` or the silence reaches ``heartbeat_s``, and at least ``min_interval_s`` has
    passed since the last transmission (``last_send_s`` −inf: never sent)."""
    since = t_s - np.asarray(last_send_s, dtype=float)
    wants = (np.asarray(error_m) > cfg.threshold_m) | (since >= cfg.heartbeat_s - TIME_EPS_S)
    return wants & (since >= cfg.min_interval_s - TIME_EPS_S)


@dataclass
class EventTrigger:
    """:func:`event_due` with each AUV's last transmission time kept (−inf before the first)."""

    cfg: EventSync
    n_auv: int
    last_send_s: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.last_send_s = np.full(self.n_auv, -np.inf)

    def due(self, t_s: float, measured_m: np.ndarray, predicted_m: np.ndarray) -> np.ndarray:
        """(N,) which AUVs want to transmit at t (positions (N, 3) in m)."""
        error = np.linalg.norm(np.asarray(measured_m) - np.asarray(predicted_m), axis=-1)
        return event_due(t_s, error, self.last_send_s, self.cfg)

    def sent(self, t_s: float, auvs: np.ndarray) -> None:
        """Record that ``auvs`` (indices or a boolean mask) transmitted at t."""
        self.last_send_s[auvs] = t_s


# --------------------------------------------------------------------------- age of information
def information_age(
    t_s: np.ndarray, rows: Receptions, pairs: np.ndarray, known_at_s: float | None
) -> np.ndarray:
    """(K, P) age (s) at each time ``t_s`` (K,) of receiver i's newest information of source j,
    for each pair (i, j) of ``pairs`` (P, 2), 0-based.

    The newest information at t is the latest send time among delivered rows j → i that arrived by
    t (a late-arriving old message does not make it newer). Before the first arrival the age counts
    from ``known_at_s`` (e.g. 0: the starting positions are known), or is NaN when that is None.
    """
    t = np.asarray(t_s, dtype=float)
    pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
    age = np.full((t.size, pairs.shape[0]), np.nan)
    ok = rows.delivered
    for p, (i, j) in enumerate(pairs):
        sel = ok & (rows.dst == i) & (rows.src == j)
        order = np.argsort(rows.t_arrival_s[sel], kind="stable")
        arrival = rows.t_arrival_s[sel][order]
        newest = np.maximum.accumulate(rows.t_send_s[sel][order]) if arrival.size else arrival
        k = np.searchsorted(arrival, t + TIME_EPS_S, side="right")
        have = k > 0
        age[have, p] = t[have] - newest[k[have] - 1]
        if known_at_s is not None:
            age[~have, p] = t[~have] - known_at_s
    return age


def age_summary(age_s: np.ndarray, stale_age_s: float) -> dict[str, float]:
    """Mean, 95th percentile and maximum of an age array (NaN ignored), and the share of its
    finite entries older than ``stale_age_s``."""
    a = np.asarray(age_s, dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"mean_s": np.nan, "p95_s": np.nan, "max_s": np.nan, "stale_fraction": np.nan}
    return {
        "mean_s": float(a.mean()),
        "p95_s": float(np.percentile(a, 95)),
        "max_s": float(a.max()),
        "stale_fraction": float(np.mean(a > stale_age_s)),
    }
