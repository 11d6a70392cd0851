"""TS 38.211 definitions shared by the receiver and the emulated UEs (SRS, low-PAPR sequences, OFDM).

Public names (others code against them):

* :func:`low_papr_sequence` -- r_{u,v}^{(α)}(n) of §5.2.2.
* :class:`SrsConfig` -- one UE's SRS resource (§6.4.1.4) with ``.sequence``, ``.subcarriers``, ``.occasion``.
* :func:`ofdm_modulate` -- grid → samples with the normal CP (§5.3.1); :func:`symbol_layout`, :func:`cp_lengths`.
* :func:`srs_waveform` -- one slot of a UE's SRS in the time domain (cached).
"""

from .numerology import (
    SYMBOLS_PER_SLOT,
    cp_lengths,
    fft_size_for,
    samples_per_slot,
    slot_duration,
    slots_per_frame,
    slots_per_subframe,
    subcarrier_spacing,
    symbol_layout,
)
from .ofdm import ofdm_modulate, subcarrier_bins
from .sequences import N_SC_RB, low_papr_sequence, pseudo_random
from .srs import (
    DEFAULT_N_RB_GRID,
    HOPPING_MODES,
    N_CS_MAX,
    PERIODICITIES,
    SrsConfig,
    srs_grid,
    srs_symbol_start,
    srs_waveform,
)

__all__ = [
    "DEFAULT_N_RB_GRID",
    "HOPPING_MODES",
    "N_CS_MAX",
    "N_SC_RB",
    "PERIODICITIES",
    "SYMBOLS_PER_SLOT",
    "SrsConfig",
    "cp_lengths",
    "fft_size_for",
    "low_papr_sequence",
    "ofdm_modulate",
    "pseudo_random",
    "samples_per_slot",
    "slot_duration",
    "slots_per_frame",
    "slots_per_subframe",
    "srs_grid",
    "srs_symbol_start",
    "srs_waveform",
    "subcarrier_bins",
    "subcarrier_spacing",
    "symbol_layout",
]
