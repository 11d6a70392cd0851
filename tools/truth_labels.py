"""Truth labels of a flown mission's measurements (issue #15, item 3): which UE really sent each one.

The world records, per capture, where every UE's SRS arrived and along which paths (world.mcap ``/srs_paths``,
:mod:`rf_emulator.srs_paths`); flight.mcap's ``/measurements`` rows hold what the receiver reported (window
``sample_index`` relative to its buffer, η̂, ε̂, antenna, subband). A row's buffer is the capture whose start is
nearest its buffer time ``t − sample_index/f_s`` (onboard stamps a buffer with the newest vehicle time it has,
tens of ms behind the capture: exact for the paper's discontinuous captures, 1 s apart); its label is
:func:`tools.linklevel.truth_labels` over the paths, at the row's antenna, of the scenario UEs on the row's subband
(same comb k_0): the owner of the path nearest the reported component (f̂ = η̂/8 − ε̂/L), None when no path starts
within L/2 of the window. Written post-run as ``RUN_DIR/truth_labels.jsonl`` (one line per measurement row, in
flight.mcap order: ``{"t", "ue_id", "antenna", "label"}``) and summarised in summary.json
(``identification_errors_by_truth_label``): a measurement is misidentified when its ``ue_id`` is not its label
(no label counts as misidentified, as in the link-level figures).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from tools.linklevel import BIG_L, N_CS_MAX, label_components


def subband_k0(scenario: Any) -> dict[int, int]:
    """Onboard's subband index → its comb's first subcarrier k_0: ``build_subbands`` over the UEs of the
    scenario's mission, at its radio's sample rate and grid (as ``onboard.flight`` builds its receiver)."""
    from onboard.dsp.channelise import build_subbands
    from onboard.mission_config import MissionConfig, make_srs_config

    cfg = MissionConfig.from_dict(scenario.mission_dict(), source=scenario.source)
    ues = [(u.ue_id, make_srs_config(u.srs)) for u in cfg.ues]
    if not ues:
        return {}
    return {sb.index: int(sb.k0) for sb in build_subbands(ues, cfg.radio.sample_rate_hz, cfg.radio.n_rb_grid)}


def label_rows(rows: list[dict], srs_paths: list[dict], subband_k0: dict[int, int]) -> list[str | None]:
    """The truth label of every measurement row (None: no UE's path near its window, or no capture recorded).

    ``rows`` flight.mcap ``/measurements`` rows (t, sample_index, antenna, subband, ue_id, eta, epsilon);
    ``srs_paths`` world.mcap ``/srs_paths`` records in capture order; ``subband_k0`` onboard's subband index →
    comb k_0 (:func:`subband_k0`).
    """
    if not rows or not srs_paths:
        return [None] * len(rows)
    starts = np.array([float(p["t_start"]) for p in srs_paths])
    fs = np.array([float(p["sample_rate"]) for p in srs_paths])
    t_buf = np.array([float(r["t"]) for r in rows]) - np.array([float(r["sample_index"]) for r in rows]) / fs[0]
    hi = np.clip(np.searchsorted(starts, t_buf), 1, max(len(starts) - 1, 1)) if len(starts) > 1 else \
        np.zeros(len(rows), int)  # fmt: skip
    lo = np.maximum(hi - 1, 0)
    idx = np.where(np.abs(starts[lo] - t_buf) <= np.abs(starts[hi] - t_buf), lo, hi)
    out: list[str | None] = [None] * len(rows)
    ant = np.array([int(r.get("antenna", 0)) for r in rows])
    sb = np.array([int(r.get("subband", 0)) for r in rows])
    w_all = np.array([int(r["sample_index"]) for r in rows])
    f_all = np.array([(float(r["eta"]) / N_CS_MAX - float(r["epsilon"]) / BIG_L) % 1.0 for r in rows])
    keys = np.stack([idx, ant, sb], axis=1)
    groups, inverse = np.unique(keys, axis=0, return_inverse=True)
    for g, (i, a, b) in enumerate(groups.tolist()):
        members = np.flatnonzero(inverse.reshape(-1) == g)
        labels = _group_labels(srs_paths[i]["ues"], subband_k0.get(b), a, w_all[members], f_all[members])
        for k, lab in zip(members.tolist(), labels):
            out[k] = lab
    return out


def _group_labels(ues: list[dict], k0: int | None, ant: int, w: np.ndarray, f_hat: np.ndarray) -> list[str | None]:
    """The labels of the rows of one (capture, antenna, subband): :func:`tools.linklevel.label_components` over the
    paths, at that antenna, of the UEs on that subband's comb."""
    paths = []
    for ue in ues:
        if k0 is not None and int(ue["k0"]) != k0:
            continue
        base = np.asarray(ue["arrivals"], float)
        for excess, _share in ue["paths"][ant] if ant < len(ue["paths"]) else []:
            paths.append((base + float(excess), ue["ue_id"], int(ue["n_cs"])))
    return label_components(w, f_hat, paths)


def labels_for_run(scenario: Any, rows: list[dict], srs_paths: list[dict]) -> list[str | None]:
    """:func:`label_rows` with the subbands of the scenario's mission (:func:`subband_k0`)."""
    return label_rows(rows, srs_paths, subband_k0(scenario) if rows else {})


def write_jsonl(path: Path, rows: list[dict], labels: list[str | None]) -> None:
    """``truth_labels.jsonl``: one ``{"t", "ue_id", "antenna", "label"}`` per row, written whole then renamed."""
    tmp = Path(str(path) + ".tmp")
    with open(tmp, "w") as f:
        for r, lab in zip(rows, labels):
            f.write(json.dumps({"t": r["t"], "ue_id": r["ue_id"], "antenna": r.get("antenna", 0), "label": lab},
                               separators=(",", ":")) + "\n")
    tmp.replace(path)


def misid_by_truth(rows: list[dict], labels: list[str | None]) -> dict[str, Any]:
    """summary.json's ``identification_errors_by_truth_label``: overall and per reported UE id, ``measurements``,
    ``misidentified`` (ue_id ≠ label, no label included), ``unlabelled`` and ``rate`` (misidentified /
    measurements, None without measurements)."""

    def block(pairs: list[tuple[str, str | None]]) -> dict[str, Any]:
        n = len(pairs)
        bad = sum(1 for said, truth in pairs if said != truth)
        return {"measurements": n, "misidentified": bad, "unlabelled": sum(1 for _, t in pairs if t is None),
                "rate": bad / n if n else None}

    pairs = [(str(r.get("ue_id")), lab) for r, lab in zip(rows, labels)]
    per: dict[str, list] = {}
    for p in pairs:
        per.setdefault(p[0], []).append(p)
    return {"all": block(pairs), "per_ue": {u: block(v) for u, v in sorted(per.items())}}
