"""The onboard SRS chain on the emulator's radio: a 6-UE, 2-subband scene through VirtualPluto's buffers.

The onboard receiver (``onboard.dsp.receiver.SrsReceiver``) must detect and identify every UE, and its subband SNR
estimates (√M/(1−√M), paper §IV-A) must agree with the emulator's link budget within 1.5 dB.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from onboard.dsp.receiver import SrsReceiver, UeSrs
from onboard.nr import SrsConfig
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto
from rf_emulator.scene import Environment, RfScene, UavPose
from rf_emulator.ue import Ue

FS = 3_840_000
FC = 2_400_000_000


def six_ues(rng, tx_power_dbm):
    """The field campaign's layout (paper §V): two 4-RB subbands, three cyclic shifts each (0, 3, 6)."""
    ues = []
    for b, (n_rrc, comb) in enumerate(((0, 0), (1, 1))):
        for j, n_cs in enumerate((0, 3, 6)):
            cfg = SrsConfig(c_srs=1, b_srs=1, n_rrc=n_rrc, n_shift=1, k_tc_bar=comb, n_cs=n_cs, n_id=10 + b)
            az = 2 * np.pi * (3 * b + j) / 6
            pos = [45.0 * np.cos(az), 45.0 * np.sin(az), 1.5]
            ues.append(Ue.random(f"ue{3 * b + j + 1}", cfg, pos, rng, tx_power_dbm=tx_power_dbm))
    return ues


@pytest.mark.parametrize("tx_power_dbm", [-27.0, -20.0])
def test_onboard_chain_identifies_all_six_ues_and_its_snr_matches_the_link_budget(tx_power_dbm):
    rng = np.random.default_rng(2026)
    ues = six_ues(rng, tx_power_dbm)
    # subband SNRs of ~7-10 dB and ~15-18 dB (the √M/(1−√M) estimate is meant for moderate SNR, paper §IV-A);
    # UMa LOS with multipath and shadowing, noise from the pool
    scene = RfScene(ues, [600.0, 200.0, 25.0], Environment(model="UMa", los="los", shadowing=True), carrier_hz=FC,
                    rng=rng.spawn(1)[0])  # fmt: skip
    pose = UavPose(position_enu=[0.0, 0.0, 25.0], yaw=0.3)
    sdr = VirtualPluto(scene, StandaloneTimeline(interval_s=0.0, pose=pose), rng=rng.spawn(1)[0], rx_lo=FC)
    sdr.sample_rate = FS
    sdr.rx_rf_bandwidth = FS
    sdr.gain_control_mode_chan0 = sdr.gain_control_mode_chan1 = "manual"
    sdr.rx_hardwaregain_chan0 = sdr.rx_hardwaregain_chan1 = 60
    sdr.rx_buffer_size = 1 << 16
    receiver = SrsReceiver([UeSrs(u.ue_id, u.srs) for u in ues], FS, 10)
    meas = []
    for _ in range(5):
        buffers = sdr.rx()
        assert np.max(np.abs(buffers[0].real)) < 2047  # no clipping at this gain
        meas += receiver.process(buffers, sdr.last_capture_start_s)
    n_cs = {u.ue_id: u.srs.n_cs for u in ues}
    seen = defaultdict(set)
    for m in meas:
        seen[m.antenna].add(m.ue_id)
        assert m.eta == n_cs[m.ue_id]  # identified by its own cyclic shift
    for ant in (0, 1):
        assert seen[ant] == set(n_cs), f"antenna {ant} saw {sorted(seen[ant])}"
    # subband SNR: the receiver's estimate against the sum of its UEs' SNRs in the link budget
    links = scene.link_report(0.05, pose)
    subband_of = {u.ue_id: u.srs.n_rrc for u in ues}
    for ant in (0, 1):
        for sb in (0, 1):
            budget = 10 * np.log10(sum(10 ** (lk["snr_db"] / 10) for lk in links
                                       if lk["antenna"] == ant and subband_of[lk["ue_id"]] == sb))  # fmt: skip
            est = [m.snr_db for m in meas if m.antenna == ant and m.subband == sb]
            assert 3.0 < budget < 20.0  # the estimator's range of validity
            assert np.median(est) == pytest.approx(budget, abs=1.5), (ant, sb)
