"""The seeds app (taichidem.apps.seeds): mean, spread and ordering over hand-made summaries."""
import json
import statistics

import pytest

from taichidem.apps import seeds

META = dict(preset="paper", strain_rate=0.5, max_strain=0.15, element_size=0.003)


def write_run(folder, seed, peaks):
    folder.mkdir()
    samples = [dict(id=sid, peak_q_Pa=q, peak_phi_deg=30.0 + i, max_contraction=0.01, final_eps_v=-0.01,
                    porosity_consolidated=0.15) for i, (sid, q) in enumerate(peaks.items())]
    (folder / "summary.json").write_text(json.dumps(dict(meta=dict(META, seed=seed), samples=samples)))
    return folder


def test_mean_std_range_and_order(tmp_path):
    """Known values: mean, sample standard deviation (n-1) and range per sample; a run whose
    S-2 peak is below S-3 does not count as ordered."""
    a = write_run(tmp_path / "a", 1, {"S-1": 2.0e6, "S-2": 1.8e6, "S-3": 1.5e6, "S-4": 1.2e6})
    b = write_run(tmp_path / "b", 2, {"S-1": 2.4e6, "S-2": 1.4e6, "S-3": 1.6e6, "S-4": 1.0e6})
    agg = seeds.aggregate(seeds.load([a, b]))
    q1 = agg["samples"]["S-1"]["peak_q_Pa"]
    assert q1["mean"] == pytest.approx(2.2e6, rel=1e-12)
    assert q1["std"] == pytest.approx(statistics.stdev([2.0e6, 2.4e6]), rel=1e-12)
    assert (q1["min"], q1["max"]) == (2.0e6, 2.4e6)
    assert agg["samples"]["S-4"]["seeds"] == [1, 2]
    assert agg["runs_ordered_by_edges"] == 1
    assert "1 of 2" in seeds.format_table(agg)


def test_runs_with_other_settings_are_refused(tmp_path):
    a = write_run(tmp_path / "a", 1, {"S-1": 2.0e6})
    b = write_run(tmp_path / "b", 2, {"S-1": 2.0e6})
    doc = json.loads((b / "summary.json").read_text())
    doc["meta"]["strain_rate"] = 0.25
    (b / "summary.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="strain_rate"):
        seeds.aggregate(seeds.load([a, b]))


def test_missing_summary_exits_2(tmp_path, capsys):
    """A folder without a summary: exit 2 and one line naming the file it looked for."""
    assert seeds.main([str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(tmp_path / "nothing" / "summary.json") in err, err
