"""onboard.nr against TS 38.211: sequences, SRS configuration and mapping, numerology, OFDM, waveform."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.nr import (
    SrsConfig,
    cp_lengths,
    low_papr_sequence,
    ofdm_modulate,
    samples_per_slot,
    srs_symbol_start,
    srs_waveform,
    symbol_layout,
)
from onboard.nr.sequences import largest_prime_below, pseudo_random
from onboard.nr.tables import PHI, SRS_BANDWIDTH

FS = 3.84e6
N = 128


# ------------------------------------------------------------------ §5.2.2 low-PAPR sequences
@pytest.mark.parametrize("m_zc", [6, 12, 18, 24, 30, 36, 48, 72, 96, 144, 288])
def test_unit_modulus_all_groups(m_zc):
    for u in range(30):
        for v in (0, 1) if m_zc >= 72 else (0,):
            r = low_papr_sequence(m_zc, u, v, alpha=0.7)
            assert r.shape == (m_zc,)
            np.testing.assert_allclose(np.abs(r), 1.0, atol=1e-12)


def test_table_24_values_including_u18():
    # Table 5.2.2.2-4, u = 18: φ(0) = −3 (one open stack has +3 there)
    r = low_papr_sequence(24, 18)
    phi18 = [-3, 1, -3, 1, -3, -3, 1, -3, 1, -3, -3, -3, -3, -3, 1, -3, -3, 1, 1, -3, 1, 1, -3, -3]
    np.testing.assert_allclose(r, np.exp(1j * np.pi / 4 * np.array(phi18)), atol=1e-12)
    phi0 = [-1, -3, 3, -1, 3, 1, 3, -1, 1, -3, -1, -3, -1, 1, 3, -3, -1, -3, 3, 3, 3, -3, -3, -3]
    np.testing.assert_allclose(low_papr_sequence(24, 0), np.exp(1j * np.pi / 4 * np.array(phi0)), atol=1e-12)


def test_table_6_u15_and_table_shapes():
    assert PHI[6][15] == (1, 1, 1, -1, 3, -3)  # Table 5.2.2.2-1 (one open stack has −1 at n = 0)
    for m, rows in PHI.items():
        assert len(rows) == 30 and all(len(r) == m for r in rows)
        assert all(set(r) <= {-3, -1, 1, 3} for r in rows)
        assert len(set(rows)) == 30, f"Table for M_ZC={m} has duplicate rows"


def test_alpha_is_phase_ramp():
    base = low_papr_sequence(24, 5)
    shifted = low_papr_sequence(24, 5, alpha=2 * np.pi * 3 / 8)
    np.testing.assert_allclose(shifted, base * np.exp(1j * 2 * np.pi * 3 / 8 * np.arange(24)), atol=1e-12)


def test_m30_formula():
    n = np.arange(30)
    for u in (0, 7, 29):
        expected = np.exp(-1j * np.pi * (u + 1) * (n + 1) * (n + 2) / 31)
        np.testing.assert_allclose(low_papr_sequence(30, u), expected, atol=1e-12)


def test_zadoff_chu_cyclic_extension():
    assert largest_prime_below(36) == 31 and largest_prime_below(72) == 71 and largest_prime_below(48) == 47
    # M_ZC = 36, u = 0: q_bar = 31/31 = 1 -> q = floor(1.5) + v (−1)^2 = 1 + v
    for v, q in ((0, 1), (1, 2)):
        if v == 1:
            m_zc = 72  # v = 1 exists from M_ZC = 72: N_ZC = 71, q_bar = 71/31 = 2.29 -> q = 2 + v(−1)^4 = 3
            n_zc, q = 71, 3
        else:
            m_zc, n_zc = 36, 31
        m = np.arange(m_zc) % n_zc
        expected = np.exp(-1j * np.pi * q * m * (m + 1) / n_zc)
        np.testing.assert_allclose(low_papr_sequence(m_zc, 0, v), expected, atol=1e-9)
    # the prime-length Zadoff-Chu core has an ideal periodic autocorrelation
    x = low_papr_sequence(96, 11)[:89]
    ac = np.fft.ifft(np.abs(np.fft.fft(x)) ** 2)
    assert abs(ac[0]) == pytest.approx(89.0, rel=1e-9) and np.max(np.abs(ac[1:])) < 1e-9


def test_q_with_odd_floor_2qbar():
    # M_ZC = 72: N_ZC = 71; u = 2: q_bar = 213/31 = 6.87, floor(2 q_bar) = 13 is odd, so q = floor(7.37) − v = 6
    m = np.arange(72) % 71
    np.testing.assert_allclose(low_papr_sequence(72, 2, 1), np.exp(-1j * np.pi * 6 * m * (m + 1) / 71), atol=1e-9)
    np.testing.assert_allclose(low_papr_sequence(72, 2, 0), np.exp(-1j * np.pi * 7 * m * (m + 1) / 71), atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"m_zc": 20, "u": 0}, "5.2.2"),
        ({"m_zc": 24, "u": 30}, "0..29"),
        ({"m_zc": 24, "u": 0, "v": 1}, "M_ZC >= 72"),
        ({"m_zc": 72, "u": 0, "v": 2}, "0 or 1"),
    ],
)
def test_low_papr_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        low_papr_sequence(**kwargs)


def test_pseudo_random_structure():
    # c_init = 0: x2 stays zero, so c(n) = x1(n + 1600) and obeys x1's recursion c(n+31) = c(n+3) ^ c(n)
    c = pseudo_random(0, 200).astype(int)
    assert np.all(c[31:] == (c[3:-28] ^ c[:-31]))
    c2 = pseudo_random(12345, 200).astype(int)
    assert not np.array_equal(c, c2)
    # a window taken at an offset is the same sequence
    np.testing.assert_array_equal(pseudo_random(77, 50, offset=30), pseudo_random(77, 80)[30:])


# ------------------------------------------------------------------ §6.4.1.4 SRS configuration
def test_bandwidth_table_structure_and_values():
    assert len(SRS_BANDWIDTH) == 64
    assert SRS_BANDWIDTH[0] == ((4, 1), (4, 1), (4, 1), (4, 1))
    assert SRS_BANDWIDTH[9] == ((32, 1), (16, 2), (8, 2), (4, 2))
    assert SRS_BANDWIDTH[63] == ((272, 1), (16, 17), (8, 2), (4, 2))
    for c, row in enumerate(SRS_BANDWIDTH):
        assert row[0][1] == 1
        for b in range(3):  # each level tiles the one above: m_SRS,b = m_SRS,b+1 · N_b+1
            assert row[b][0] == row[b + 1][0] * row[b + 1][1], f"C_SRS={c}, b={b}"
        assert all(m % 4 == 0 for m, _ in row)


def test_config_derived_values():
    c = SrsConfig()
    assert (c.m_srs_b, c.m_sc_b, c.n_cs_max, c.k0, c.periodicity_slots) == (4, 24, 8, 0, 1)
    assert SrsConfig(k_tc=4, n_cs=11).n_cs_max == 12 and SrsConfig(k_tc=4).m_sc_b == 12
    assert SrsConfig(k_tc=8, n_cs=5).m_sc_b == 6
    assert SrsConfig(n_cs=3).alpha == pytest.approx(2 * np.pi * 3 / 8)
    assert SrsConfig(c_srs=13, b_srs=1).m_sc_b == 24 * 12 // 2
    c = SrsConfig(n_shift=1, k_tc_bar=1)
    np.testing.assert_array_equal(c.subcarriers(), 13 + 2 * np.arange(24))
    assert c.symbols == (13,)
    assert SrsConfig(start_symbol=8, n_symbols=4, repetition=2).symbols == (8, 9, 10, 11)


def test_two_subbands_from_nrrc():
    # C_SRS = 1, B_SRS = 1: 8 RBs split into two 4-RB subbands by n_RRC (no hopping)
    lo = SrsConfig(c_srs=1, b_srs=1, n_shift=1, n_rrc=0)
    hi = SrsConfig(c_srs=1, b_srs=1, n_shift=1, n_rrc=1)
    assert (lo.k0, hi.k0) == (12, 60)
    assert set(lo.subcarriers()).isdisjoint(hi.subcarriers())


@pytest.mark.parametrize(
    "field, value, clause",
    [
        ("mu", 5, "Table 4.2-1"),
        ("c_srs", 64, "Table 6.4.1.4.3-1"),
        ("b_srs", 4, "Table 6.4.1.4.3-1"),
        ("k_tc", 3, "6.4.1.4.1"),
        ("k_tc_bar", 2, "6.4.1.4.3"),
        ("n_cs", 8, "6.4.1.4.2"),
        ("n_id", 1024, "6.4.1.4.2"),
        ("n_shift", 269, "6.4.1.4.3"),
        ("n_rrc", 68, "6.4.1.4.3"),
        ("n_symbols", 3, "6.4.1.4.1"),
        ("start_symbol", 14, "6.4.1.4.1"),
        ("periodicity", 3, "6.4.1.4.4"),
        ("offset", 1, "6.4.1.4.4"),
        ("hopping", "both", "6.4.1.4.2"),
    ],
)
def test_config_rejects_with_clause(field, value, clause):
    with pytest.raises(ValueError, match=f"SrsConfig.{field}.*{clause}"):
        SrsConfig(**{field: value})


def test_config_rejects_wrong_types_and_combinations():
    with pytest.raises(TypeError, match="SrsConfig.n_cs"):
        SrsConfig(n_cs=1.0)
    with pytest.raises(ValueError, match="start_symbol.*exceeds"):
        SrsConfig(start_symbol=12, n_symbols=4)
    with pytest.raises(ValueError, match="repetition"):
        SrsConfig(n_symbols=1, repetition=2)
    assert SrsConfig(k_tc=4, n_cs=11).n_cs == 11  # 0..11 valid for K_TC = 4


def test_occasions():
    c = SrsConfig(periodicity=5, offset=2)
    assert [s for s in range(20) if c.occasion(0, s)] == [2, 7, 12, 17]
    c = SrsConfig(periodicity=40, offset=25)  # 20 slots a frame at μ = 1
    hits = [(f, s) for f in range(4) for s in range(20) if c.occasion(f, s)]
    assert hits == [(1, 5), (3, 5)]
    assert all(SrsConfig().occasion(3, s) for s in range(20))
    with pytest.raises(ValueError, match="slot"):
        SrsConfig().occasion(0, 20)


def test_frequency_hopping_visits_every_subband():
    # C_SRS = 9: 32 RBs = 2 x 2 x 2 subbands of 4 RBs; b_hop = 0 < B_SRS = 3 hops over all eight
    c = SrsConfig(c_srs=9, b_srs=3, b_hop=0, periodicity=2)
    assert c.frequency_hopping
    k0s = [int(c.subcarriers(slot, frame=0)[0]) for slot in range(0, 16, 2)]
    assert sorted(k0s) == [48 * i for i in range(8)]
    # the hop pattern repeats with period 8 occasions
    k0s_next = [int(c.subcarriers(slot, frame=0)[0]) for slot in range(16, 20, 2)]
    k0s_next += [int(c.subcarriers(slot, frame=1)[0]) for slot in range(0, 12, 2)]
    assert k0s_next == k0s
    # b_hop >= B_SRS: no hopping, position from n_RRC alone
    fixed = SrsConfig(c_srs=9, b_srs=3, b_hop=3, n_rrc=5)
    assert {int(fixed.subcarriers(s)[0]) for s in range(20)} == {fixed.k0}


def test_frequency_hopping_two_subbands_alternate():
    c = SrsConfig(c_srs=1, b_srs=1, b_hop=0)
    assert [int(c.subcarriers(s)[0]) for s in range(4)] == [0, 48, 0, 48]


def test_group_hopping():
    fixed = SrsConfig(n_id=47)
    assert {fixed.group_and_sequence(s, 13) for s in range(20)} == {(17, 0)}
    hop = SrsConfig(n_id=47, hopping="groupHopping")
    groups = [hop.group_and_sequence(s, 13)[0] for s in range(20)]
    assert all(0 <= u < 30 for u in groups) and len(set(groups)) > 5
    assert all(hop.group_and_sequence(s, 13)[1] == 0 for s in range(20))
    # the sequence follows the group
    u3 = groups[3]
    np.testing.assert_allclose(hop.sequence(3, 13), low_papr_sequence(24, u3), atol=1e-12)


def test_sequence_hopping():
    short = SrsConfig(n_id=3, hopping="sequenceHopping")  # M_sc,b = 24 < 72: v stays 0
    assert {short.group_and_sequence(s, 13) for s in range(20)} == {(3, 0)}
    long_ = SrsConfig(n_id=3, c_srs=2, hopping="sequenceHopping")  # 12 RBs, K_TC = 2: M_sc,b = 72
    vs = [long_.group_and_sequence(s, 13)[1] for s in range(20)]
    assert set(vs) == {0, 1}


# ------------------------------------------------------------------ §5.3.1 numerology and OFDM
def test_cp_lengths_and_slot_lengths():
    assert cp_lengths(128, 1) == (9, 11)
    assert cp_lengths(256, 1) == (18, 22)
    assert cp_lengths(128, 0) == (9, 10)
    assert samples_per_slot(128, 1) == 1920  # 0.5 ms at 3.84 MS/s
    assert samples_per_slot(128, 0) == 1920  # 1 ms at 1.92 MS/s
    assert samples_per_slot(2048, 1) == 30720
    starts, cps = symbol_layout(128, 1, 0)
    assert cps[0] == 11 and set(cps[1:]) == {9}
    assert symbol_layout(128, 1, 1)[1][0] == 11  # every slot starts a half subframe at μ = 1
    # μ = 0: long CPs at l = 0 and 7 of the (1 ms) slot
    assert [i for i, cp in enumerate(symbol_layout(128, 0, 0)[1]) if cp == 10] == [0, 7]
    # μ = 2: four slots per subframe, long CP on the first symbol of slots 0 and 2 only
    assert [symbol_layout(128, 2, s)[1][0] for s in range(4)] == [13, 9, 13, 9]
    assert sum(samples_per_slot(128, 2, s) for s in range(4)) == 7680  # 1 ms at 7.68 MS/s
    with pytest.raises(ValueError, match="whole samples"):
        cp_lengths(64, 1)  # 4.5 samples


def test_ofdm_places_subcarrier_k_at_k_minus_half_grid():
    n_sc = 120
    for k in (0, 37, 60, 119):
        grid = np.zeros((n_sc, 14), dtype=complex)
        grid[k, 5] = 1.0
        x = ofdm_modulate(grid, N, mu=1)
        starts, cps = symbol_layout(N, 1, 0)
        useful = x[starts[5] + cps[5] : starts[5] + cps[5] + N]
        spectrum = np.fft.fft(useful) / np.sqrt(N)
        assert np.argmax(np.abs(spectrum)) == (k - n_sc // 2) % N
        assert np.sum(np.abs(useful) ** 2) == pytest.approx(1.0)  # Parseval: energy = Σ|a|²
        # the CP is the tail of the symbol
        np.testing.assert_allclose(x[starts[5] : starts[5] + cps[5]], useful[-cps[5] :])


def test_ofdm_rejects_bad_grid():
    with pytest.raises(ValueError, match="does not fit"):
        ofdm_modulate(np.zeros((128, 14)), 128)
    with pytest.raises(ValueError, match="2-D"):
        ofdm_modulate(np.zeros(12), 128)


# ------------------------------------------------------------------ SRS in the time domain
def _useful(x, config, slot=0):
    start = srs_symbol_start(config, FS, slot)
    return x[start : start + N]


def test_waveform_power_zeros_and_spectrum():
    c = SrsConfig(n_shift=1, k_tc_bar=1, n_cs=3, n_id=9)
    x = srs_waveform(c, FS, n_rb_grid=10)
    assert x.shape == (1920,)
    u = _useful(x, c)
    assert np.mean(np.abs(u) ** 2) == pytest.approx(1.0)
    start = srs_symbol_start(c, FS)
    assert np.all(x[: start - 9] == 0) and start == 1920 - 128
    spectrum = np.fft.fft(u) / np.sqrt(N)
    bins = (c.subcarriers() - 60) % N
    beta = np.sqrt(N / 24)
    np.testing.assert_allclose(spectrum[bins], beta * c.sequence(0, 13), atol=1e-9)
    others = np.setdiff1d(np.arange(N), bins)
    assert np.max(np.abs(spectrum[others])) < 1e-9


def test_waveform_halves_identical_even_k0_and_flipped_odd_k0():
    even = _useful(srs_waveform(SrsConfig(n_shift=1, n_cs=5), FS), SrsConfig())
    np.testing.assert_allclose(even[64:], even[:64], atol=1e-12)
    odd = _useful(srs_waveform(SrsConfig(n_shift=1, k_tc_bar=1, n_cs=5), FS), SrsConfig())
    np.testing.assert_allclose(odd[64:], -odd[:64], atol=1e-12)
    # K_TC = 4: four quarters, each the previous one turned by e^{j2π k0 / 4}
    c4 = SrsConfig(k_tc=4, k_tc_bar=1, n_shift=2)
    q = _useful(srs_waveform(c4, FS), c4)
    k0_baseband = c4.k0 - 60
    rot = np.exp(1j * 2 * np.pi * k0_baseband / 4)
    np.testing.assert_allclose(q[32:64], rot * q[:32], atol=1e-12)


def test_cyclic_shift_orthogonality_over_half_symbol():
    # the paper's Σ_{n<L} s_i[n] s_j*[n] ≈ 0 for different cyclic shifts in one subband
    halves = [_useful(srs_waveform(SrsConfig(n_shift=1, n_cs=i, n_id=4), FS), SrsConfig())[:64] for i in range(8)]
    energy = np.vdot(halves[0], halves[0]).real
    for i in range(8):
        for j in range(8):
            inner = abs(np.vdot(halves[j], halves[i]))
            if i == j:
                assert inner == pytest.approx(energy)
            else:
                assert inner < 1e-9 * energy
    # a cyclic shift n_cs is a circular advance of L·n_cs/8 samples (L = N/2), times a phase from k0
    s0 = _useful(srs_waveform(SrsConfig(n_shift=1, n_id=4), FS), SrsConfig())
    s3 = _useful(srs_waveform(SrsConfig(n_shift=1, n_id=4, n_cs=3), FS), SrsConfig())
    k0_baseband = 12 - 60
    shifted = np.roll(s0, -3 * (N // 2) // 8) * np.exp(-1j * 2 * np.pi * k0_baseband * 3 * (N // 2) / 8 / N)
    np.testing.assert_allclose(s3, shifted, atol=1e-9)


def test_waveform_occasions_cache_and_checks():
    c = SrsConfig(periodicity=4, offset=1)
    assert not np.any(srs_waveform(c, FS, slot=0))
    assert np.any(srs_waveform(c, FS, slot=1))
    a = srs_waveform(c, FS, slot=5)
    assert a is srs_waveform(c, FS, slot=5)  # cached
    assert not a.flags.writeable
    with pytest.raises(ValueError, match="beyond a grid"):
        srs_waveform(SrsConfig(n_shift=8), FS, n_rb_grid=10)
    with pytest.raises(ValueError, match="whole multiple"):
        srs_waveform(SrsConfig(), 3.8e6 + 1)
    # 7.68 MS/s: a 256-point FFT, 3840 samples a slot, same unit power
    x = srs_waveform(SrsConfig(), 7.68e6, n_rb_grid=20)
    assert x.shape == (3840,)
    assert np.mean(np.abs(x[-256:]) ** 2) == pytest.approx(1.0)


def test_waveform_multi_symbol_and_hopping():
    c = SrsConfig(c_srs=1, b_srs=1, b_hop=0, start_symbol=10, n_symbols=2, repetition=1, n_shift=1)
    x = srs_waveform(c, FS, n_rb_grid=10)
    starts, cps = symbol_layout(N, 1, 0)
    for symbol in (10, 11):
        u = x[starts[symbol] + cps[symbol] : starts[symbol] + cps[symbol] + N]
        spectrum = np.fft.fft(u)
        k = c.subcarriers(0, symbol)
        assert np.sum(np.abs(spectrum[(k - 60) % N]) ** 2) == pytest.approx(np.sum(np.abs(spectrum) ** 2))
    # with R = 1 the two symbols of one slot hop to different subbands
    assert c.subcarriers(0, 10)[0] != c.subcarriers(0, 11)[0]
    assert np.all(x[: starts[10]] == 0) and np.all(x[starts[12] :] == 0)
