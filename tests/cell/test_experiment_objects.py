"""Per-object results of an experiment over a part library (cell.experiments.objects): each object's
numbers from its own trials only, the objects.csv table and the figures per object, and run_experiment
writing them when the trials span several objects."""
from __future__ import annotations

import csv

import pytest

from cell.experiments.objects import by_object, make_object_figures, object_metrics, write_object_summary
from cell.experiments.results import headline
from cell.experiments.runner import run_experiment
from cell.experiments.spec import TrialSpec
from cell.experiments.trial import observed_class


def _rec(obj, mag, observed, predicted, seed=0, tol=0.002):
    spec = TrialSpec(object=obj, strategy="caging", seed=seed, displacement=(mag, 0, 0), unit="tolerance")
    return {"id": f"{obj}{mag}{seed}{observed}", "strategy": "caging", "seed": seed, "observed": observed,
            "observed_class": observed_class(observed), "prediction": {"predicted": predicted},
            "agree": observed_class(observed) == predicted, "error": None,
            "disturbance": {"magnitude_rel": mag, "effective_displacement": [mag * tol, 0.0, 0.0]},
            "timing": {"wall_s": 1.0}, "plan": {"tolerance": tol, "outline_height": 0.018},
            "plan_key": None, "spec": spec.to_dict()}


RECS = ([_rec("teddy", 0.0, "grasped-predicted", "predicted-grasp", s) for s in range(3)]
        + [_rec("teddy", 1.5, "grasped-other", "predicted-grasp")]
        + [_rec("random_urdfs/004", 0.5, "finger-on-object", "predicted-grasp", s, 0.001) for s in range(2)]
        + [_rec("random_urdfs/004", 1.0, "grasped-predicted", "predicted-grasp", 5, 0.001)])


def test_each_object_is_counted_from_its_own_trials():
    groups = by_object(RECS)
    assert list(groups) == ["teddy", "random_urdfs/004"] and [len(v) for v in groups.values()] == [4, 3]
    m = object_metrics(RECS)
    assert m["teddy"]["strategies"]["caging"]["success_rate"] == 0.75
    assert m["teddy"]["agreement"] == 0.75
    assert m["random_urdfs/004"]["strategies"]["caging"]["success_rate"] == pytest.approx(1 / 3)
    assert m["random_urdfs/004"]["strategies"]["caging"]["n_in_region"] == 3


def test_agreement_among_trials_with_a_prediction_leaves_plan_failures_out():
    failed = _rec("duck", 0.0, "plan-failure", None)
    failed["prediction"] = None
    failed["agree"] = False
    h = headline(RECS + [failed, dict(failed, id="x")])
    assert h["n"] == 9 and h["n_predicted"] == 7
    assert h["agreement"] == pytest.approx(4 / 9) and h["agreement_predicted"] == pytest.approx(4 / 7)


def test_certain_predictions_and_the_closing_are_counted_apart():
    """agreement_certain counts only the predictions the outline's error cannot change; the certain region only
    their successes; a part that reached the predicted grasp and slipped in the lift agrees (closed_class)
    but not finally, and counts against lift_held_after_predicted_closing."""
    def rec(i, observed, predicted, uncertain, closed=None):
        r = _rec("teddy", 0.1 * i, observed, predicted)
        r["prediction"] = {"predicted": predicted, "uncertain": uncertain}
        r["closed_class"] = observed_class(closed or observed)
        r["agree"] = r["closed_class"] == predicted
        r["agree_final"] = r["observed_class"] == predicted
        return r

    recs = [rec(0, "grasped-predicted", "predicted-grasp", False),
            rec(1, "lost", "predicted-grasp", False, closed="grasped-predicted"),     # slipped in the lift
            rec(2, "finger-on-object", "predicted-grasp", True),                      # within the error band
            rec(3, "finger-on-object", "finger-on-object", False),
            rec(4, "grasped-predicted", "finger-on-object", True)]
    h = headline(recs)
    assert (h["n_predicted"], h["n_certain"]) == (5, 3) and h["coverage_certain"] == pytest.approx(0.6)
    assert h["agreement_certain"] == 1.0 and h["agreement_predicted"] == pytest.approx(3 / 5)
    assert h["agreement_predicted_final"] == pytest.approx(2 / 5)
    assert h["n_closed_predicted"] == 3 and h["lift_held_after_predicted_closing"] == pytest.approx(2 / 3)
    c = h["strategies"]["caging"]
    assert (c["n_in_region"], c["n_in_certain_region"]) == (3, 2)
    assert c["success_in_region"] == pytest.approx(1 / 3) and c["success_in_certain_region"] == pytest.approx(0.5)


def test_objects_table_and_figures(tmp_path):
    path = write_object_summary(RECS, tmp_path / "objects.csv")
    rows = {r["object"]: r for r in csv.DictReader(open(path))}
    assert set(rows) == {"teddy", "random_urdfs/004"}
    t = rows["teddy"]
    assert (t["n"], t["success_rate"], t["agreement"]) == ("4", "0.75", "0.75")
    assert t["outcomes"] == "grasped-other 1; grasped-predicted 3"
    assert float(t["tolerance_mm_median"]) == pytest.approx(2.0) and float(t["outline_height_mm"]) == 18.0
    assert float(rows["random_urdfs/004"]["tolerance_mm_median"]) == pytest.approx(1.0)
    figs = make_object_figures(tmp_path, RECS, "tolerance", "lib", [0.0, 0.5, 1.0, 2.0])
    names = sorted(str(f.relative_to(tmp_path)) for f in figs)
    assert names == sorted(["objects.png"] + [f"objects/{o}/{f}" for o in ("teddy", "random_urdfs-004")
                                               for f in ("success_vs_displacement.png", "tolerance_region.png",
                                                         "confusion.png")])
    for f in figs:
        assert f.stat().st_size > 5_000


def test_an_experiment_over_two_objects_writes_their_table_and_metrics(tmp_path):
    cfg = tmp_path / "two.toml"
    cfg.write_text('name = "two"\n[grid]\nobjects = ["pear", "peanut"]\nstrategies = ["caging"]\n'
                   '[displacement]\nmode = "grid"\nunit = "tolerance"\nmagnitudes = [0.0, 1.0, 2.0]\n'
                   'directions = 2\n')
    out = tmp_path / "o"
    run_experiment(cfg, out, workers=0, progress=False, figures=False,
                   trial_fn="tests.cell.test_experiment:fake_trial")
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert set(m["objects"]) == {"pear", "peanut"}
    assert all(v["n"] == 5 for v in m["objects"].values())
    rows = list(csv.DictReader(open(out / "objects.csv")))
    assert sorted(r["object"] for r in rows) == ["peanut", "pear"]
