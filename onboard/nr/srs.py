"""Sounding reference signal of TS 38.211 §6.4.1.4: configuration, sequence, mapping, time domain.

One antenna port (p = 1000) is modelled, as in the paper (§III-B); the SRS resource is periodic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .numerology import (
    SYMBOLS_PER_SLOT,
    fft_size_for,
    samples_per_slot,
    slots_per_frame,
    slots_per_subframe,
    symbol_layout,
)
from .ofdm import ofdm_modulate
from .sequences import N_SC_RB, low_papr_sequence, pseudo_random_bits
from .tables import SRS_BANDWIDTH

PERIODICITIES = (1, 2, 4, 5, 8, 10, 16, 20, 32, 40, 64, 80, 160, 320, 640, 1280, 2560)
"""Allowed T_SRS in slots (TS 38.331 SRS-PeriodicityAndOffset, used by TS 38.211 §6.4.1.4.4)."""

HOPPING_MODES = ("neither", "groupHopping", "sequenceHopping")
"""groupOrSequenceHopping of TS 38.211 §6.4.1.4.2."""

N_CS_MAX = {2: 8, 4: 12, 8: 6}
"""Maximum number of cyclic shifts n_cs^max per comb K_TC (TS 38.211 §6.4.1.4.2)."""

FRAMES_PER_SFN_CYCLE = 1024
"""System frame numbers n_f run 0..1023."""


@dataclass(frozen=True)
class SrsConfig:
    """One UE's SRS resource (TS 38.211 §6.4.1.4, RRC names of TS 38.331 in brackets).

    Parameters
    ----------
    mu : int
        Numerology μ, 0..4 (Δf = 15·2^μ kHz).
    c_srs, b_srs, b_hop : int
        Bandwidth configuration C_SRS 0..63 and B_SRS 0..3 (Table 6.4.1.4.3-1) and hopping bandwidth b_hop 0..3
        [freqHopping]. Frequency hopping is on when b_hop < B_SRS; the default b_hop = 3 disables it.
    k_tc : int
        Transmission comb K_TC ∈ {2, 4, 8} [transmissionComb].
    k_tc_bar : int
        Comb offset k̄_TC, 0..K_TC−1 [combOffset].
    n_cs : int
        Cyclic shift n_SRS^cs, 0..n_cs^max−1 with n_cs^max = 8, 12, 6 for K_TC = 2, 4, 8 [cyclicShift].
    n_id : int
        Sequence identity n_ID^SRS, 0..1023 [sequenceId].
    n_shift : int
        Frequency-domain shift n_shift in resource blocks, 0..268 [freqDomainShift].
    n_rrc : int
        Frequency-domain position n_RRC, 0..67 [freqDomainPosition].
    start_symbol : int
        First SRS symbol l_0 in the slot, 0..13; l_0 = N_symb^slot − 1 − l_offset, so 13 is the last symbol
        [startPosition l_offset = 13 − start_symbol].
    n_symbols : int
        Number of consecutive SRS symbols N_symb^SRS ∈ {1, 2, 4} [nrofSymbols].
    repetition : int
        Repetition factor R ∈ {1, 2, 4}, R <= N_symb^SRS [repetitionFactor].
    periodicity, offset : int
        T_SRS in slots (one of :data:`PERIODICITIES`) and T_offset 0..T_SRS−1 (§6.4.1.4.4).
    hopping : str
        'neither', 'groupHopping' or 'sequenceHopping' (§6.4.1.4.2) [groupOrSequenceHopping].
    """

    mu: int = 1
    c_srs: int = 0
    b_srs: int = 0
    b_hop: int = 3
    k_tc: int = 2
    k_tc_bar: int = 0
    n_cs: int = 0
    n_id: int = 0
    n_shift: int = 0
    n_rrc: int = 0
    start_symbol: int = 13
    n_symbols: int = 1
    repetition: int = 1
    periodicity: int = 1
    offset: int = 0
    hopping: str = "neither"

    def __post_init__(self) -> None:
        def check_int(name: str) -> int:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise TypeError(f"SrsConfig.{name} must be an int, got {value!r}")
            return int(value)

        for name in (
            "mu", "c_srs", "b_srs", "b_hop", "k_tc", "k_tc_bar", "n_cs", "n_id", "n_shift", "n_rrc",
            "start_symbol", "n_symbols", "repetition", "periodicity", "offset",
        ):  # fmt: skip
            object.__setattr__(self, name, check_int(name))

        def bad(field: str, why: str) -> ValueError:
            return ValueError(f"SrsConfig.{field} = {getattr(self, field)!r}: {why}")

        if not 0 <= self.mu <= 4:
            raise bad("mu", "numerology must be 0..4 (TS 38.211 Table 4.2-1)")
        if not 0 <= self.c_srs <= 63:
            raise bad("c_srs", "C_SRS must be 0..63 (TS 38.211 Table 6.4.1.4.3-1)")
        if not 0 <= self.b_srs <= 3:
            raise bad("b_srs", "B_SRS must be 0..3 (TS 38.211 Table 6.4.1.4.3-1)")
        if not 0 <= self.b_hop <= 3:
            raise bad("b_hop", "b_hop must be 0..3 (TS 38.211 §6.4.1.4.3)")
        if self.k_tc not in N_CS_MAX:
            raise bad("k_tc", "the transmission comb K_TC must be 2, 4 or 8 (TS 38.211 §6.4.1.4.1)")
        if not 0 <= self.k_tc_bar < self.k_tc:
            raise bad("k_tc_bar", f"the comb offset must be 0..K_TC−1 = 0..{self.k_tc - 1} (TS 38.211 §6.4.1.4.3)")
        if not 0 <= self.n_cs < self.n_cs_max:
            raise bad("n_cs", f"the cyclic shift must be 0..{self.n_cs_max - 1} for K_TC = {self.k_tc} "
                      "(TS 38.211 §6.4.1.4.2)")  # fmt: skip
        if not 0 <= self.n_id <= 1023:
            raise bad("n_id", "n_ID^SRS must be 0..1023 (TS 38.211 §6.4.1.4.2)")
        if not 0 <= self.n_shift <= 268:
            raise bad("n_shift", "n_shift must be 0..268 (TS 38.211 §6.4.1.4.3)")
        if not 0 <= self.n_rrc <= 67:
            raise bad("n_rrc", "n_RRC must be 0..67 (TS 38.211 §6.4.1.4.3)")
        if self.n_symbols not in (1, 2, 4):
            raise bad("n_symbols", "N_symb^SRS must be 1, 2 or 4 (TS 38.211 §6.4.1.4.1)")
        if not 0 <= self.start_symbol <= SYMBOLS_PER_SLOT - 1:
            raise bad("start_symbol", "l_0 must be 0..13 (TS 38.211 §6.4.1.4.1)")
        if self.start_symbol + self.n_symbols > SYMBOLS_PER_SLOT:
            raise bad("start_symbol", f"l_0 + N_symb^SRS = {self.start_symbol + self.n_symbols} exceeds the 14 "
                      "symbols of a slot (TS 38.211 §6.4.1.4.1)")  # fmt: skip
        if self.repetition not in (1, 2, 4) or self.repetition > self.n_symbols:
            raise bad("repetition", f"R must be 1, 2 or 4 and at most N_symb^SRS = {self.n_symbols} "
                      "(TS 38.211 §6.4.1.4.1)")  # fmt: skip
        if self.periodicity not in PERIODICITIES:
            raise bad("periodicity", f"T_SRS must be one of {PERIODICITIES} slots (TS 38.211 §6.4.1.4.4)")
        if not 0 <= self.offset < self.periodicity:
            raise bad("offset", f"T_offset must be 0..T_SRS−1 = 0..{self.periodicity - 1} (TS 38.211 §6.4.1.4.4)")
        if self.hopping not in HOPPING_MODES:
            raise bad("hopping", f"must be one of {HOPPING_MODES} (TS 38.211 §6.4.1.4.2)")

    # ----------------------------------------------------------------- derived quantities
    @property
    def n_cs_max(self) -> int:
        """n_cs^max: 8, 12, 6 for K_TC = 2, 4, 8 (§6.4.1.4.2)."""
        return N_CS_MAX[self.k_tc]

    @property
    def alpha(self) -> float:
        """Cyclic shift α = 2π n_cs / n_cs^max in rad (§6.4.1.4.2, one port)."""
        return 2 * math.pi * self.n_cs / self.n_cs_max

    @property
    def m_srs_b(self) -> int:
        """m_SRS,b in resource blocks for b = B_SRS (Table 6.4.1.4.3-1)."""
        return SRS_BANDWIDTH[self.c_srs][self.b_srs][0]

    @property
    def m_sc_b(self) -> int:
        """Sequence length M_sc,b^SRS = m_SRS,b · N_sc^RB / K_TC (§6.4.1.4.3): 24 for 4 RBs with K_TC = 2."""
        return self.m_srs_b * N_SC_RB // self.k_tc

    @property
    def frequency_hopping(self) -> bool:
        """True when b_hop < B_SRS (§6.4.1.4.3)."""
        return self.b_hop < self.b_srs

    @property
    def periodicity_slots(self) -> int:
        """T_SRS in slots."""
        return self.periodicity

    @property
    def period_s(self) -> float:
        """T_SRS in seconds."""
        return self.periodicity * 1e-3 / slots_per_subframe(self.mu)

    @property
    def k0(self) -> int:
        """First subcarrier k_0 of the comb at the first hop (n_SRS = 0), counted from the grid's subcarrier 0."""
        return self._k0(0)

    @property
    def symbols(self) -> tuple[int, ...]:
        """The slot's SRS symbols l_0 + l', l' = 0..N_symb^SRS−1."""
        return tuple(range(self.start_symbol, self.start_symbol + self.n_symbols))

    # ----------------------------------------------------------------- time domain behaviour
    def occasion(self, frame: int, slot: int) -> bool:
        """Whether slot ``slot`` of frame ``frame`` carries this SRS: (N_slot^frame n_f + n_s − T_offset) mod T_SRS
        = 0 (§6.4.1.4.4)."""
        self._check_slot(slot)
        return (slots_per_frame(self.mu) * (frame % FRAMES_PER_SFN_CYCLE) + slot - self.offset) % self.periodicity == 0

    def n_srs(self, frame: int, slot: int, symbol: int) -> int:
        """SRS transmission counter n_SRS of a periodic resource (§6.4.1.4.3)."""
        l_prime = self._l_prime(symbol)
        count = (slots_per_frame(self.mu) * (frame % FRAMES_PER_SFN_CYCLE) + slot - self.offset) // self.periodicity
        return count * (self.n_symbols // self.repetition) + l_prime // self.repetition

    def group_and_sequence(self, slot: int, symbol: int) -> tuple[int, int]:
        """(u, v) of the base sequence in ``symbol`` of ``slot`` (§6.4.1.4.2 group/sequence hopping)."""
        self._check_slot(slot)
        l_prime = self._l_prime(symbol)
        index = slot * SYMBOLS_PER_SLOT + self.start_symbol + l_prime
        f_gh, v = 0, 0
        if self.hopping == "groupHopping":
            bits = pseudo_random_bits(self.n_id, 8 * slots_per_frame(self.mu) * SYMBOLS_PER_SLOT)
            chunk = bits[8 * index : 8 * index + 8].astype(np.int64)
            f_gh = int(np.sum(chunk << np.arange(8))) % 30
        elif self.hopping == "sequenceHopping" and self.m_sc_b >= 6 * N_SC_RB:
            bits = pseudo_random_bits(self.n_id, slots_per_frame(self.mu) * SYMBOLS_PER_SLOT)
            v = int(bits[index])
        return (f_gh + self.n_id) % 30, v

    def sequence(self, slot: int = 0, symbol: int | None = None) -> np.ndarray:
        """The M_sc,b^SRS sequence values r(n, l') mapped on the comb in ``symbol`` (default: first SRS symbol)
        of ``slot`` (§6.4.1.4.2), unit modulus, before the amplitude scaling β_SRS."""
        symbol = self.start_symbol if symbol is None else symbol
        u, v = self.group_and_sequence(slot, symbol)
        return low_papr_sequence(self.m_sc_b, u, v, self.alpha)

    def subcarriers(self, slot: int = 0, symbol: int | None = None, frame: int = 0) -> np.ndarray:
        """Grid subcarriers k_0 + K_TC·n, n = 0..M_sc,b^SRS−1, of ``symbol`` (default: first SRS symbol) of
        ``slot`` in ``frame`` (§6.4.1.4.3; frame and slot matter only with frequency hopping)."""
        symbol = self.start_symbol if symbol is None else symbol
        self._check_slot(slot)
        k0 = self._k0(self.n_srs(frame, slot, symbol)) if self.frequency_hopping else self._k0(0)
        return k0 + self.k_tc * np.arange(self.m_sc_b)

    def highest_subcarrier(self) -> int:
        """Largest grid subcarrier this resource can occupy over all hops (to check it fits a grid)."""
        m0 = SRS_BANDWIDTH[self.c_srs][0][0]
        return self.n_shift * N_SC_RB + self.k_tc_bar + (m0 * N_SC_RB - self.k_tc)

    def grid_overflow(self, n_rb_grid: int) -> str | None:
        """Why this resource does not fit a carrier grid of ``n_rb_grid`` RBs, or None when it fits.

        The SRS may occupy, over all hops and n_RRC positions, the m_SRS,0 RBs of C_SRS (Table 6.4.1.4.3-1)
        from k̄_0 = n_shift·12 + k̄_TC (§6.4.1.4.3); all of it must lie within the grid's 12·n_rb_grid subcarriers.
        """
        n_sc = int(n_rb_grid) * N_SC_RB
        hi = self.highest_subcarrier()
        if hi < n_sc:
            return None
        m0 = SRS_BANDWIDTH[self.c_srs][0][0]
        return (f"the SRS is wider than the carrier: C_SRS = {self.c_srs} spans m_SRS,0 = {m0} RBs (B_SRS = "
                f"{self.b_srs}: m_SRS,b = {self.m_srs_b} RBs placed within them by n_RRC; TS 38.211 Table "
                f"6.4.1.4.3-1) from n_shift = {self.n_shift} RBs, reaching subcarrier {hi}, beyond the "
                f"{n_rb_grid}-RB grid ({n_sc} subcarriers); lower c_srs or n_shift, or widen the grid")

    # ----------------------------------------------------------------- internals
    def _check_slot(self, slot: int) -> None:
        if not 0 <= slot < slots_per_frame(self.mu):
            raise ValueError(f"slot = {slot}: n_s,f must be 0..{slots_per_frame(self.mu) - 1} at numerology {self.mu}")

    def _l_prime(self, symbol: int) -> int:
        if symbol not in self.symbols:
            raise ValueError(f"symbol {symbol} carries no SRS; this resource occupies symbols {self.symbols}")
        return symbol - self.start_symbol

    def _k0(self, n_srs: int) -> int:
        """k_0^(p) = k̄_0 + Σ_b K_TC M_sc,b n_b with k̄_0 = n_shift N_sc^RB + k̄_TC (§6.4.1.4.3, one port)."""
        table = SRS_BANDWIDTH[self.c_srs]
        k0 = self.n_shift * N_SC_RB + self.k_tc_bar
        for b in range(self.b_srs + 1):
            m_b, n_b_count = table[b]
            base = (4 * self.n_rrc // m_b) % n_b_count
            if not self.frequency_hopping or b <= self.b_hop:
                n_b = base
            else:
                n_b = (self._f_b(b, n_srs) + 4 * self.n_rrc // m_b) % n_b_count
            k0 += m_b * N_SC_RB * n_b  # K_TC · M_sc,b = m_SRS,b · N_sc^RB
        return k0

    def _f_b(self, b: int, n_srs: int) -> int:
        """F_b(n_SRS) of §6.4.1.4.3, with N_{b_hop} = 1."""
        table = SRS_BANDWIDTH[self.c_srs]

        def n_(bb: int) -> int:
            return 1 if bb == self.b_hop else table[bb][1]

        prod_b = math.prod(n_(bb) for bb in range(self.b_hop, b + 1))
        prod_bm1 = math.prod(n_(bb) for bb in range(self.b_hop, b))
        n_b = n_(b)
        if n_b % 2 == 0:
            return (n_b // 2) * ((n_srs % prod_b) // prod_bm1) + (n_srs % prod_b) // (2 * prod_bm1)
        return (n_b // 2) * (n_srs // prod_bm1)


DEFAULT_N_RB_GRID = 10
"""Default grid width: 10 resource blocks (120 subcarriers), the widest whole-RB grid of a 128-point FFT."""


def srs_grid(config: SrsConfig, n_rb_grid: int, slot: int = 0, frame: int = 0) -> np.ndarray:
    """The slot's resource grid (12·n_rb_grid, 14) with the SRS sequence on its comb, zeros elsewhere.

    Unit-modulus resource elements (β_SRS = 1); empty if the slot is no SRS occasion.
    """
    n_sc = n_rb_grid * N_SC_RB
    grid = np.zeros((n_sc, SYMBOLS_PER_SLOT), dtype=complex)
    if not config.occasion(frame, slot):
        return grid
    if config.highest_subcarrier() >= n_sc:
        raise ValueError(
            f"SRS reaches subcarrier {config.highest_subcarrier()}, beyond a grid of {n_rb_grid} RBs "
            f"({n_sc} subcarriers); widen n_rb_grid or lower n_shift/C_SRS"
        )
    for symbol in config.symbols:
        grid[config.subcarriers(slot, symbol, frame), symbol] = config.sequence(slot, symbol)
    return grid


@lru_cache(maxsize=512)
def _slot_waveform(
    mu: int, k_tc: int, m_sc_b: int, alpha: float, fft_size: int, n_rb_grid: int, slot_in_subframe: int,
    content: tuple[tuple[int, int, int, int], ...],
) -> np.ndarray:  # fmt: skip
    n_sc = n_rb_grid * N_SC_RB
    grid = np.zeros((n_sc, SYMBOLS_PER_SLOT), dtype=complex)
    beta = math.sqrt(fft_size / m_sc_b)  # unit mean power over the useful part of each SRS symbol
    for symbol, u, v, k0 in content:
        grid[k0 + k_tc * np.arange(m_sc_b), symbol] = beta * low_papr_sequence(m_sc_b, u, v, alpha)
    x = ofdm_modulate(grid, fft_size, mu=mu, slot=slot_in_subframe)
    x.setflags(write=False)
    return x


def srs_waveform(
    config: SrsConfig,
    sample_rate: float,
    n_rb_grid: int = DEFAULT_N_RB_GRID,
    slot: int = 0,
    frame: int = 0,
) -> np.ndarray:
    """One slot of the UE's transmitted baseband: its SRS on the configured symbols, zeros elsewhere.

    Parameters
    ----------
    config : SrsConfig
        The UE's SRS resource.
    sample_rate : float
        Samples per second; the FFT size is sample_rate / Δf (3.84 MS/s at μ = 1 → 128) and must give whole-sample
        cyclic prefixes (§5.3.1).
    n_rb_grid : int
        Width of the resource grid in RBs, centred on the LO: subcarrier k at (k − 6·n_rb_grid)·Δf.
    slot, frame : int
        Slot n_s,f (0..10·2^μ−1) and frame n_f; the result is all zeros if this is not an SRS occasion
        (§6.4.1.4.4).

    Returns
    -------
    numpy.ndarray
        Read-only complex128 array of :func:`~onboard.nr.numerology.samples_per_slot` samples (1920 at
        3.84 MS/s, μ = 1). Normalisation: mean power |x|² = 1 over the useful part (N samples, CP excluded) of each
        SRS symbol; the CP repeats the symbol's tail. Results are cached: repeated calls are cheap.
    """
    fft_size = fft_size_for(sample_rate, config.mu)
    n_sc = n_rb_grid * N_SC_RB
    if n_sc >= fft_size:
        raise ValueError(f"n_rb_grid = {n_rb_grid} ({n_sc} subcarriers) does not fit the {fft_size}-point FFT")
    if config.highest_subcarrier() >= n_sc:
        raise ValueError(
            f"SRS reaches subcarrier {config.highest_subcarrier()}, beyond a grid of {n_rb_grid} RBs "
            f"({n_sc} subcarriers); widen n_rb_grid or lower n_shift/C_SRS"
        )
    slot_in_subframe = slot % slots_per_subframe(config.mu)
    if not config.occasion(frame, slot):
        return _zeros(samples_per_slot(fft_size, config.mu, slot))
    content = []
    for symbol in config.symbols:
        u, v = config.group_and_sequence(slot, symbol)
        k0 = int(config.subcarriers(slot, symbol, frame)[0])
        content.append((symbol, u, v, k0))
    return _slot_waveform(
        config.mu, config.k_tc, config.m_sc_b, config.alpha, fft_size, n_rb_grid, slot_in_subframe, tuple(content)
    )


@lru_cache(maxsize=16)
def _zeros(n: int) -> np.ndarray:
    z = np.zeros(n, dtype=complex)
    z.setflags(write=False)
    return z


def srs_symbol_start(config: SrsConfig, sample_rate: float, slot: int = 0, symbol: int | None = None) -> int:
    """Index, within the slot, of the first useful (post-CP) sample of an SRS symbol (default: the first)."""
    fft_size = fft_size_for(sample_rate, config.mu)
    symbol = config.start_symbol if symbol is None else symbol
    starts, cps = symbol_layout(fft_size, config.mu, slot)
    return int(starts[symbol] + cps[symbol])
