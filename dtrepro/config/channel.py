"""The ``comm.channel`` and ``comm.sync`` sections: the acoustic medium eq (9) exchanges over.

Table 1 gives one channel number, the bit rate "T_b 10^3 bps"; it stays where it is,
``energy.bit_rate_bps`` (the rate whose bit duration is E_total's T_b), and the message size stays
``comm.message_bits`` (256 bits): the channel reads both, so each has one source. Everything else
here is not in the paper; the defaults follow the measured modem numbers of the BlueROV2 class:
Water Linked M64 (64 bit/s, ~1 packet/s, ~0.5 s latency, ~200 m range), EvoLogics S2C (~0.33 s
airtime for 16 bytes, ~0.09 s processing), the ahoi modem's delivery ratio over range (0.95 at
12 m, 0.52 at 152 m, 0 at 200 m), and sound at ~1500 m/s.

Unions are told apart by ``kind``; an error inside a member names the field by the path a user
writes (``loss.p``), not by pydantic's tag (``loss.bernoulli.p``): see
:func:`dtrepro.config._base.untag_kind`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from dtrepro.config._base import (
    FieldRuleError,
    NonNegFloat,
    PositiveFloat,
    Strict,
    kind_union,
)

Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
OpenProbability = Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]


# --------------------------------------------------------------------------- loss models
class NoLoss(Strict):
    """Every message is delivered."""

    kind: Literal["none"] = "none"


class BernoulliLoss(Strict):
    """Each message to each receiver is lost independently with probability ``p``."""

    kind: Literal["bernoulli"]
    p: Probability = Field(description="loss probability per message and receiver")


class GilbertElliottLoss(Strict):
    """Bursty loss: a two-state (good/bad) Markov chain per directed link.

    The chain is a discrete-time chain that steps once every ``step_s`` seconds; the transition
    probabilities are per step. A message sent at t is lost with ``loss_good`` or ``loss_bad``
    according to its link's state at the step containing t. Stationary share of the bad state
    π_bad = p_gb / (p_gb + p_bg); mean bad sojourn 1 / p_bg steps (``step_s / p_bg`` seconds).
    """

    kind: Literal["gilbert_elliott"]
    step_s: PositiveFloat = Field(1.0, description="the chain's time step (s)")
    p_good_to_bad_per_step: OpenProbability
    p_bad_to_good_per_step: OpenProbability
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0

    @property
    def bad_share(self) -> float:
        """π_bad = p_gb / (p_gb + p_bg), the stationary probability of the bad state."""
        p_gb, p_bg = self.p_good_to_bad_per_step, self.p_bad_to_good_per_step
        return p_gb / (p_gb + p_bg)

    @property
    def mean_loss(self) -> float:
        """Stationary loss probability (1 − π_bad) loss_good + π_bad loss_bad."""
        return (1.0 - self.bad_share) * self.loss_good + self.bad_share * self.loss_bad

    @property
    def mean_burst_s(self) -> float:
        """Mean sojourn in the bad state, step_s / p_bg (s)."""
        return self.step_s / self.p_bad_to_good_per_step

    @classmethod
    def from_mean(cls, mean_loss: float, mean_burst_s: float, step_s: float) -> GilbertElliottLoss:
        """The chain with ``loss_good = 0``, ``loss_bad = 1`` whose stationary loss is
        ``mean_loss`` and whose mean bad sojourn is ``mean_burst_s`` (s).

        p_bg = step_s / mean_burst_s and p_gb = p_bg π / (1 − π) with π = mean_loss; a
        :class:`pydantic.ValidationError` if either falls outside (0, 1].
        """
        p_bg = step_s / mean_burst_s
        p_gb = p_bg * mean_loss / (1.0 - mean_loss) if mean_loss < 1 else math.inf
        return cls(
            kind="gilbert_elliott",
            step_s=step_s,
            p_good_to_bad_per_step=p_gb,
            p_bad_to_good_per_step=p_bg,
        )


class RangeLoss(Strict):
    """Delivery ratio against distance, interpolated linearly between the table's points.

    Below the first distance the first ratio holds, beyond the last the last. Example: the ahoi
    modem's measured ratios 0.95 at 12 m, 0.52 at 152 m, 0 at 200 m.
    """

    kind: Literal["range"]
    distances_m: Annotated[list[NonNegFloat], Field(min_length=1)]
    delivery_ratios: Annotated[list[Probability], Field(min_length=1)]

    @model_validator(mode="after")
    def _monotone(self) -> RangeLoss:
        d, r = self.distances_m, self.delivery_ratios
        if len(d) != len(r):
            raise FieldRuleError(
                "delivery_ratios", f"{len(r)} ratios for {len(d)} distances (one per distance)"
            )
        for k in range(1, len(d)):
            if d[k] <= d[k - 1]:
                raise FieldRuleError(
                    f"distances_m.{k}",
                    f"{d[k]:g} m is not above {d[k - 1]:g} m (strictly increasing)",
                )
            if r[k] > r[k - 1]:
                raise FieldRuleError(
                    f"delivery_ratios.{k}", f"{r[k]:g} exceeds {r[k - 1]:g} (non-increasing)"
                )
        return self


LossConfig = kind_union(NoLoss, BernoulliLoss, GilbertElliottLoss, RangeLoss, default="none")


# --------------------------------------------------------------------------- outages
class Outage(Strict):
    """An AUV (it neither sends nor receives) or a link (both directions) silent on [t0_s, t1_s).

    AUVs are numbered from 1 as in the paper. That the AUVs exist and the interval lies within
    the horizon is checked against the scenario where the channel is wired in.
    """

    auv: Annotated[int, Field(ge=1)] | None = None
    link: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=2, max_length=2)] | None = (
        None
    )
    t0_s: NonNegFloat
    t1_s: NonNegFloat

    @model_validator(mode="after")
    def _one_target(self) -> Outage:
        if (self.auv is None) == (self.link is None):
            raise FieldRuleError("auv", "give exactly one of auv and link")
        if self.link is not None and self.link[0] == self.link[1]:
            raise FieldRuleError("link", f"{self.link} joins an AUV to itself")
        if self.t1_s <= self.t0_s:
            raise FieldRuleError("t1_s", f"{self.t1_s:g} s is not after t0_s = {self.t0_s:g} s")
        return self


# --------------------------------------------------------------------------- channels
class IdealChannel(Strict):
    """Eq (9) as the paper states it: every message arrives at once, none is lost."""

    kind: Literal["ideal"] = "ideal"


class AcousticChannel(Strict):
    """One shared half-duplex acoustic medium with TDMA access.

    A slot holds one message's airtime (``comm.message_bits / energy.bit_rate_bps``: Table 1's
    10^3 bps, the rate whose bit duration is E_total's T_b, so it is not repeated here), the guard
    time and the largest propagation delay (``max_range_m / sound_speed_mps``); a round is one
    slot per AUV. A message arrives after its airtime, its propagation delay, the processing
    delay, a seeded jitter (uniform on [0, ``jitter_s``]) and ``extra_delay_s``.
    """

    kind: Literal["acoustic"]
    guard_time_s: NonNegFloat = Field(0.01, description="idle time closing each slot")
    sound_speed_mps: PositiveFloat = Field(1500.0, description="speed of sound in water")
    max_range_m: PositiveFloat = Field(
        100.0,
        description="the longest distance a slot's propagation allowance covers; a receiver "
        "farther away loses the message (the ahoi modem delivers nothing at 200 m)",
    )
    processing_delay_s: NonNegFloat = Field(0.09, description="EvoLogics S2C: ~0.09 s")
    jitter_s: NonNegFloat = Field(0.01, description="width of the uniform delay jitter")
    extra_delay_s: NonNegFloat = Field(0.0, description="added latency (queueing, relays)")
    medium_access: Literal["tdma"] = Field("tdma", description="one slot per AUV per round")
    energy_per: Literal["broadcast", "unicast"] = Field(
        "broadcast",
        description="one broadcast per slot (the sender's amplifier term at its farthest planned "
        "neighbour plus each receiver's electronics term) or one E_total message per planned link",
    )
    loss: LossConfig = NoLoss()
    outages: list[Outage] = Field([], description="scheduled silences of AUVs or links")
    stale_age_s: PositiveFloat = Field(
        10.0,
        description="a neighbour's newest information older than this is recorded as stale",
    )
    payload: Literal["twin_estimate", "measured"] = Field(
        "twin_estimate",
        description="what an AUV with a twin sends of itself: its twin's state (its estimate, "
        "corrected by its own measurements at every sync part) or its latest raw measurement; "
        "AUVs without a twin always send the measurement",
    )
    periodic_sync_part: Literal["full_rounds", "slot_starts"] = Field(
        "full_rounds",
        description="how eq (9)'s sync part comm.sync_s is read when one TDMA round is longer: "
        "it lasts max(1, floor(sync_s / round)) full rounds (full_rounds) or holds the slots "
        "that start within sync_s (slot_starts: an AUV whose slot starts later never sends)",
    )


    def slot_s(self, message_bits: float, bit_rate_bps: float, messages_per_slot: int = 1) -> float:
        """One TDMA slot (s): ``messages_per_slot`` airtimes (bits / bit rate) back to back, the
        guard time and the largest propagation delay ``max_range_m / sound_speed_mps``."""
        airtime = messages_per_slot * float(message_bits) / float(bit_rate_bps)
        return airtime + self.guard_time_s + self.max_range_m / self.sound_speed_mps

    def round_s(
        self, n_auv: int, message_bits: float, bit_rate_bps: float, messages_per_slot: int = 1
    ) -> float:
        """One TDMA round (s): one slot per AUV."""
        return n_auv * self.slot_s(message_bits, bit_rate_bps, messages_per_slot)


ChannelConfig = kind_union(IdealChannel, AcousticChannel, default="ideal")


# --------------------------------------------------------------------------- synchronisation
class PeriodicSync(Strict):
    """Eq (9): the AUVs transmit in the first ``comm.sync_s`` of every window T_w
    (``comm.window_T_w_s``)."""

    kind: Literal["periodic"] = "periodic"


class EventSync(Strict):
    """Sender-side event triggering: AUV i transmits when its measured position departs from the
    prediction its neighbours' copies run by more than ``threshold_m``, or after ``heartbeat_s``
    of silence, never sooner than ``min_interval_s`` after its last transmission (at least one
    TDMA round, checked where the channel is wired in)."""

    kind: Literal["event"]
    threshold_m: PositiveFloat = Field(
        0.1, description="prediction error (m) of the sender's own copy that triggers a message"
    )
    heartbeat_s: PositiveFloat = Field(10.0, description="longest silence (s) of an AUV")
    min_interval_s: NonNegFloat = Field(
        2.0,
        description="shortest time (s) between two messages of one AUV; at least one TDMA round "
        "(no Zeno behaviour)",
    )

    @model_validator(mode="after")
    def _interval_within_heartbeat(self) -> EventSync:
        if self.min_interval_s > self.heartbeat_s:
            raise FieldRuleError(
                "min_interval_s",
                f"{self.min_interval_s:g} s exceeds heartbeat_s = {self.heartbeat_s:g} s",
            )
        return self


SyncConfig = kind_union(PeriodicSync, EventSync, default="periodic")
