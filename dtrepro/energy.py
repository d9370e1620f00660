"""Communication energy: the paper's E_total model, a Thorp-absorption variant, message ledgers.

Paper (Results, "Comparison with other swarm controllers", after ref. 30):

    E_total(m, l) = 2 m E_elec + m T_b C H exp(P(f̄) l)

for transmitting and receiving ``m`` bits over ``l`` metres. Table 1 constants and their readings
live in :class:`dtrepro.config.EnergyConfig`. The ledger functions build message tables
(``t, src, dst, bits, distance_m, energy_J``) from a link schedule; the simulator fills the same
table from its own transmissions. Pure functions: no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported where a table is built (~0.2 s to import)
    import pandas as pd

    from dtrepro.config import EnergyConfig

LEDGER_COLUMNS = ("t", "src", "dst", "bits", "distance_m", "energy_J")


@dataclass(frozen=True)
class EnergyModel:
    """Constants of E_total (SI units; see EnergyConfig for the printed forms and the values:
    :meth:`from_config` builds the model from the config, the only place they are set).

    Parameters
    ----------
    E_elec_J_per_bit : energy to process one bit (J/bit).
    T_b : T_b of E_total: the bit duration 1/bit rate (s; ``energy.T_b_reading: bit_duration``,
        1e-3 s at Table 1's 10^3 bps) or the printed number itself as a factor
        (``T_b_reading: factor``, 1e3) — :func:`bit_term_T_b`.
    C : coefficient (printed "4.2 * 10^-9.5").
    H_m : depth H (m).
    P_f_per_m : absorption coefficient P(f̄) (1/m).
    kind : ``"paper"`` (exp(P l)) or ``"thorp"`` (l^k a(f)^l with Thorp's a(f)).
    f_bar_kHz, spreading_k : carrier frequency (kHz) and spreading factor of the Thorp variant.
    """

    E_elec_J_per_bit: float
    T_b: float
    C: float
    H_m: float
    P_f_per_m: float
    kind: str
    f_bar_kHz: float
    spreading_k: float

    @classmethod
    def from_config(cls, section: EnergyConfig) -> EnergyModel:
        """The model of an ``energy`` config section (the one source of its values)."""
        return cls(
            E_elec_J_per_bit=section.E_elec_J_per_bit,
            T_b=bit_term_T_b(section.bit_rate_bps, section.T_b_reading),
            C=section.C,
            H_m=section.H_m,
            P_f_per_m=section.P_f_per_m,
            kind=section.model,
            f_bar_kHz=section.f_bar_kHz,
            spreading_k=section.spreading_k,
        )

    def __post_init__(self) -> None:
        if self.kind not in ("paper", "thorp"):
            raise ValueError(f"energy model kind must be 'paper' or 'thorp', not {self.kind!r}")


def bit_term_T_b(bit_rate_bps: float, reading: str) -> float:
    """T_b of E_total from Table 1's one number "T_b 10^3 bps".

    ``"bit_duration"`` (the paper's text: T_b is the bit duration): T_b = 1 / bit rate, 1e-3 s at
    10^3 bps; ``"factor"``: the printed number used as it stands, 1e3. The path term
    m T_b C H e^{P l} moves by bit_rate² (10⁶ at 10^3 bps) between the readings; with the bit
    duration the electronics term 2 m E_elec dominates every message. The ratio of two ledgers of
    similar link lengths stays about their ratio of message counts under either reading.
    """
    if reading == "bit_duration":
        return 1.0 / bit_rate_bps
    if reading == "factor":
        return float(bit_rate_bps)
    raise ValueError(f"T_b reading must be 'bit_duration' or 'factor', not {reading!r}")


def thorp_absorption_db_per_km(f_kHz: float | np.ndarray) -> float | np.ndarray:
    """Thorp's absorption coefficient a(f) in dB/km for f in kHz.

    a(f) = 0.11 f²/(1 + f²) + 44 f²/(4100 + f²) + 2.75e-4 f² + 0.003.
    """
    f2 = np.asarray(f_kHz, dtype=float) ** 2
    out = 0.11 * f2 / (1 + f2) + 44 * f2 / (4100 + f2) + 2.75e-4 * f2 + 0.003
    return float(out) if np.ndim(out) == 0 else out


def thorp_attenuation(distance_m: float | np.ndarray, f_kHz: float, k: float) -> np.ndarray:
    """Path loss A(l, f) = (l / 1 m)^k · a(f)^(l / 1 km), a(f) = 10^(a_dB(f)/10) (linear per km)."""
    l = np.asarray(distance_m, dtype=float)
    a_lin = 10 ** (thorp_absorption_db_per_km(f_kHz) / 10)
    return np.power(np.maximum(l, 0.0), k) * np.power(a_lin, l / 1000.0)


def message_energy_J(
    bits: float | np.ndarray, distance_m: float | np.ndarray, model: EnergyModel
) -> np.ndarray:
    """E_total(m, l) in joules for ``bits`` sent over ``distance_m`` (vectorised)."""
    m = np.asarray(bits, dtype=float)
    l = np.asarray(distance_m, dtype=float)
    electronics = 2.0 * m * model.E_elec_J_per_bit
    if model.kind == "paper":
        path = np.exp(model.P_f_per_m * l)
    else:
        path = thorp_attenuation(l, model.f_bar_kHz, model.spreading_k)
    return electronics + m * model.T_b * model.C * model.H_m * path


def ledger_from_schedule(
    times_s: np.ndarray,
    links: Sequence[tuple[int, int]],
    distances_m: np.ndarray,
    bits: float,
    model: EnergyModel,
) -> pd.DataFrame:
    """Ledger of a schedule: at every time, each link carries one message in each direction.

    Parameters
    ----------
    times_s : (K,) transmission instants.
    links : undirected links (i, j), 0-based.
    distances_m : (K, L) or (L,) link lengths at those instants.
    bits : message size (bits).

    Returns
    -------
    DataFrame with :data:`LEDGER_COLUMNS`; ``src``/``dst`` use the paper's 1-based numbering.
    """
    t = np.asarray(times_s, dtype=float)
    links_arr = np.asarray(links, dtype=int).reshape(-1, 2)
    d = np.broadcast_to(np.asarray(distances_m, dtype=float), (t.size, links_arr.shape[0]))
    src = np.concatenate([links_arr[:, 0], links_arr[:, 1]])
    dst = np.concatenate([links_arr[:, 1], links_arr[:, 0]])
    tt = np.repeat(t, src.size)
    dd = np.tile(np.concatenate([d, d], axis=1), 1).reshape(-1)
    ss = np.tile(src, t.size)
    rr = np.tile(dst, t.size)
    import pandas as pd

    frame = pd.DataFrame(
        {
            "t": tt,
            "src": ss + 1,
            "dst": rr + 1,
            "bits": np.full(tt.size, float(bits)),
            "distance_m": dd,
        }
    )
    frame["energy_J"] = message_energy_J(
        frame["bits"].to_numpy(), frame["distance_m"].to_numpy(), model
    )
    return frame


def windowed_times(horizon_s: float, dt_s: float, window_s: float, sync_s: float) -> np.ndarray:
    """Control instants in the first ``sync_s`` of every window of length ``window_s`` (eq 9)."""
    n = int(round(horizon_s / dt_s))
    t = np.arange(n) * dt_s
    phase = np.mod(t + 1e-9, window_s)
    return t[phase < sync_s - 1e-9]


def continuous_times(horizon_s: float, dt_s: float) -> np.ndarray:
    """Every control instant over the horizon (the no-twin baseline)."""
    n = int(round(horizon_s / dt_s))
    return np.arange(n) * dt_s


def cumulative_energy(ledger: pd.DataFrame, times_s: np.ndarray) -> np.ndarray:
    """Cumulative ledger energy (J) at each of ``times_s`` (inclusive)."""
    if ledger.empty:
        return np.zeros(len(times_s))
    order = np.argsort(ledger["t"].to_numpy(), kind="stable")
    t = ledger["t"].to_numpy()[order]
    e = np.cumsum(ledger["energy_J"].to_numpy()[order])
    idx = np.searchsorted(t, times_s, side="right")
    return np.where(idx > 0, e[np.maximum(idx - 1, 0)], 0.0)
