"""Knob 5 of the accuracy study: the neighbour-list skin.

Owns: ``skin_rows`` and ``skin_key``.

Neighbour-list skin. Speed from the interleaved timing (below) of one world per skin; the
biaxial shear with each skin (peak q against the smallest skin: the level of summation-order
noise, a floor for every comparison); after timed runs and along the shears, a brute-force check
of the contact set (every disc pair of different bodies, all against all) against the list's
contacts on the same state (a missed contact is one the brute force finds and the list lacks).
"""
from __future__ import annotations

from taichidem.studies.accuracy.config import (
    DEFAULTS,
    Study,
    is_default,
)
from taichidem.studies.accuracy.rows import record_peaks, shear_of


def skin_rows(study: Study, res: dict, timing: dict) -> None:
    """Knob 5: speed from the interleaved timing (case ("skin", f)) of the first seed's
    consolidated sample, and (skin_biaxial) the biaxial shear with each skin of every seed
    (contacts checked along every shear; peak q against the smallest skin: the row's, the
    first seed's; every seed's to ``study.facts["peak_q"]``)."""
    cfg = study.config
    seed = study.seeds[0]
    skins = sorted(cfg.skins)
    found = {}
    if cfg.skin_biaxial:
        found = {s: {k: r for k in study.seeds if (r := shear_of(res, "skin", s, k)) is not None} for s in skins}
        record_peaks(study, "skin", found)
    ref = found.get(skins[0], {}).get(seed)
    for s in skins:
        t = timing[skin_key(s)]
        row = dict(seed=seed, reference=s == skins[0], skin_m=t["skin_m"], steps_per_s=t["steps_per_s"],
                   disc_steps_per_s=t["disc_steps_per_s"], time_per_step_s=t["time_per_step_s"],
                   timed_runs=t["timed_runs"], rebuilds_per_1000=t["rebuilds_per_1000"],
                   rows_per_disc=t["rows_per_disc"], missed_contacts=t["missed_contacts"],
                   contacts_checked=t["contacts_checked"], contact_checks=t["contact_checks"])
        r = found.get(s, {}).get(seed)
        if r is not None and ref is not None:
            dq = (r["peak_q"] - ref["peak_q"]) / ref["peak_q"]
            row.update(peak_q=r["peak_q"], dq_rel=dq, shear_time_s=r["shear_time_s"],
                       shear_steps=r["shear_steps"],
                       shear_rebuilds_per_1000=1000 * r["rebuilds"] / max(r["shear_steps"], 1),
                       shear_steps_per_s=r["steps_per_s"], error=abs(dq),
                       error_kind="|peak q - peak q(smallest skin)| / peak q (summation-order level)")
        for other in found.get(s, {}).values():  # the brute-force checks of every seed's shear
            row["missed_contacts"] += other["missed_contacts"]
            row["contacts_checked"] += other["contacts_checked"]
            row["contact_checks"] += other["contact_checks"]
        study.add("skin", s, **row)


def skin_key(f):
    return ("element_size", DEFAULTS["element_size"]) if is_default("skin", f) else ("skin", f)
