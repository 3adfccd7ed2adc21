"""mirefine.eval.tables: two autolabel folds combine by instances (detected-only rates by detected
instances), the folds must be the two halves of one experiment, and known datasets name their objects."""
from __future__ import annotations

import pytest

from mirefine.core.errors import InputError
from mirefine.eval.tables import check_folds, combine_folds, mean_row
from tests.helpers import autolabel_fold, fold_row


def test_rates_are_weighted_by_instances_and_detected_only_by_detections():
    # 10 instances at 50% DR4 and 30 at 10%: 4 of 40 = 20% (not the 30% of a plain mean)
    first = {"1": fold_row(10, 40.0, 50.0, 100.0)}        # 4 detected, all right
    second = {"1": fold_row(30, 20.0, 10.0, 50.0)}        # 6 detected, 3 right
    t = combine_folds(first, second)
    assert t[1]["frames"] == 40
    assert t[1]["DR4"] == pytest.approx((0.5 * 10 + 0.1 * 30) / 40 * 100)
    assert t[1]["recall"] == pytest.approx(10 / 40 * 100)
    assert t[1]["DR4_detected"] == pytest.approx((4 + 3) / 10 * 100)
    assert "nocs_err_mm" not in t[1]                 # a median does not combine; left out, not averaged


def test_an_object_in_one_half_only_keeps_its_rates_and_the_mean_is_over_objects():
    t = combine_folds({"1": fold_row(10, 40.0, 50.0, 100.0)}, {"1": fold_row(10, 40.0, 30.0, 50.0),
                                                            "5": fold_row(5, 0.0, 0.0, 0.0)})
    assert t[5]["DR4"] == 0.0 and t[5]["DR4_detected"] == 0.0       # nothing detected: 0, not a division by 0
    assert mean_row(t)["DR4"] == pytest.approx((40.0 + 0.0) / 2)


def test_the_folds_must_label_opposite_complementary_halves():
    a = autolabel_fold("A", [1, 2], [3, 4], {}, {})
    b = autolabel_fold("B", [3, 4], [1, 2], {}, {})
    check_folds(a, b)
    with pytest.raises(InputError, match="label splits A and A"):
        check_folds(a, a)
    with pytest.raises(InputError, match="the frames one labels must be the frames the other evaluates"):
        check_folds(a, autolabel_fold("B", [3], [1, 2, 4], {}, {}))
    with pytest.raises(InputError, match="differ in seeds"):
        check_folds(a, {**b, "seeds": [0]})
    with pytest.raises(InputError, match=r"b\.json: not an autolabel_lmo\.py result with a --label-split"):
        check_folds(a, {"before": {}}, names=("a.json", "b.json"))


def test_objects_are_named_where_the_dataset_is_known(tmp_path):
    from mirefine.eval.tables import object_label, object_names

    (tmp_path / "lmo" / "models").mkdir(parents=True)
    (tmp_path / "mine" / "models").mkdir(parents=True)
    names = object_names(tmp_path / "lmo" / "models")
    assert names[1] == "ape" and names[12] == "holepuncher" and len(names) == 15
    assert object_label(1, names) == "1 ape" and object_label(99, names) == "99"
    assert object_names(tmp_path / "mine" / "models") == {}          # BOP files carry ids, not names
