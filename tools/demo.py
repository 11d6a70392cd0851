"""`hil demo`: the onboard SRS chain on a synthetic 6-UE scene, printing what it found.

Six UEs in two 4-RB subbands (three cyclic shifts each, k0 of different parity), each at its own SNR, delay and
carrier offset, with the receiver's own CFO, AWGN and OFDM traffic on the other symbols, at two antennas; the
stream is fed to ``onboard.dsp.SrsReceiver`` in rx()-sized buffers and the measurements are summarised per UE.
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict

import numpy as np

from onboard.dsp.receiver import SrsReceiver, UeSrs
from tools.synthetic_scene import SceneUe, build_scene, six_ue_configs

SAMPLE_RATE = 3.84e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hil demo", description=__doc__)
    parser.add_argument("--seed", type=int, default=1, help="random seed of the scene (default 1)")
    parser.add_argument("--slots", type=int, default=400, help="slots to synthesise, 0.5 ms each (default 400)")
    parser.add_argument("--buffer", type=int, default=65536, help="samples per rx() buffer (default 65536)")
    parser.add_argument("--rx-cfo", type=float, default=7500.0, help="receiver frequency offset, Hz")
    args = parser.parse_args(argv)
    if args.slots < 10:
        parser.error("--slots must be at least 10")
    rng = np.random.default_rng(args.seed)
    cfgs = six_ue_configs()
    snrs = [15.0, 11.0, 8.0, 13.0, 10.0, 6.0]
    ues = [
        SceneUe(ue_id, cfg, snr_db=snrs[i], delay=float(350 + rng.uniform(-3, 3)), cfo_hz=float(rng.uniform(-300, 300)),
                traffic_db=-3.0)  # fmt: skip
        for i, (ue_id, cfg) in enumerate(cfgs)
    ]
    scene = build_scene(ues, args.slots, rng, sample_rate=SAMPLE_RATE, rx_cfo_hz=args.rx_cfo, quantise=True)
    rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], SAMPLE_RATE, scene.n_rb_grid)
    found = []
    for bufs, i0 in scene.buffers(args.buffer):
        found += rx.process(bufs, i0 / SAMPLE_RATE)
    n_occ = {u.ue_id: len(scene.arrivals[u.ue_id][0]) for u in ues}
    print(f"scene: {len(ues)} UEs, 2 subbands, {args.slots} slots ({args.slots * 0.5:.0f} ms) at "
          f"{SAMPLE_RATE / 1e6:.2f} MS/s, 2 antennas, receiver CFO {args.rx_cfo:+.0f} Hz")  # fmt: skip
    print(f"receiver: {rx.stats['acquisitions']} acquisitions, {rx.stats['losses']} losses, "
          f"{rx.stats['measurements']} measurements; CFO estimate {rx.cfo_hz(0, 0):+.0f} Hz")  # fmt: skip
    per: dict[str, list] = defaultdict(list)
    for m in found:
        per[m.ue_id].append(m)
    header = f"{'UE':<5}{'subband':>8}{'n_cs':>6}{'η̂':>5}{'det ant0':>10}{'det ant1':>10}{'γ̂ dB':>8}{'true dB':>9}"
    header += f"{'SNR̂ dB':>9}{'true':>7}"
    print(header)
    for (ue_id, cfg), ue in zip(cfgs, ues):
        ms = per.get(ue_id, [])
        det = Counter(m.antenna for m in ms)
        eta = Counter(m.eta for m in ms).most_common(1)[0][0] if ms else "-"
        gamma = np.mean([m.gamma_db for m in ms]) if ms else float("nan")
        snr = np.mean([m.snr_db for m in ms]) if ms else float("nan")
        sub = ms[0].subband if ms else "-"
        true_db = 10 * np.log10(scene.srs_power[ue_id])
        print(f"{ue_id:<5}{sub!s:>8}{cfg.n_cs:>6}{eta!s:>5}{det[0]:>6}/{n_occ[ue_id]:<3}{det[1]:>6}/{n_occ[ue_id]:<3}"
              f"{gamma:>8.1f}{true_db:>9.1f}{snr:>9.1f}{ue.snr_db:>7.1f}")  # fmt: skip
    totals = defaultdict(float)
    for (_, cfg), ue in zip(cfgs, ues):
        totals[cfg.k0] += 10 ** (ue.snr_db / 10)
    combined = ", ".join(f"subband {b}: {10 * np.log10(v):.1f} dB" for b, (_, v) in enumerate(sorted(totals.items())))
    print(f"SNR̂ is per subband, all of its UEs together (true {combined}); 'true' is the UE's own subband SNR.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
