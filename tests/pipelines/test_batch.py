"""The batch engine's pieces (mirefine.pipelines.batch): BOP times per image summed over objects,
the actors' share of the cores, the plan refusing a scene given twice, kept groups checked against
the plan."""
import numpy as np
import pytest

from mirefine.core.errors import InputError, OutputExists
from mirefine.data.results import PoseEstimate
from mirefine.pipelines.batch import check_kept, per_image_times
from mirefine.pipelines.batch_workers import GroupUnit, worker_layout


def _estimate(scene_id, im_id, obj_id, time):
    return PoseEstimate(scene_id, im_id, obj_id, 0.5, np.eye(3), np.zeros(3), time)


def test_an_images_time_is_the_sum_over_its_objects():
    rows = [_estimate(2, 10, 1, 0.5), _estimate(2, 11, 1, 0.5), _estimate(2, 10, 5, 0.25), _estimate(3, 10, 1, 2.0)]
    got = per_image_times(rows)
    assert [e.time for e in got] == [0.75, 0.5, 0.75, 2.0]
    assert [(e.scene_id, e.im_id, e.obj_id) for e in got] == [(e.scene_id, e.im_id, e.obj_id) for e in rows]


@pytest.mark.parametrize("workers, cpus, cores, want", [
    (1, None, 2, (2, 2)),        # one actor: every core for its Dr.Jit
    (2, None, 2, (1, 2)),        # two actors share two cores
    (4, None, 2, (1, 4)),        # more actors than cores: one thread each, Ray offered enough CPUs to start them
    (2, 3, 8, (3, 8)),           # told
])
def test_each_actor_gets_its_share_of_the_cores(workers, cpus, cores, want):
    assert worker_layout(workers, cpus, cores) == want


def test_worker_layout_refuses_no_workers():
    with pytest.raises(InputError, match="--workers must be a positive integer for Ray, got 0"):
        worker_layout(0)


def test_kept_groups_must_be_the_plans():
    unit = GroupUnit(0, "/data/test/000002", 2, 1, 0, (3, 8), np.eye(4)[None].repeat(2, 0), "/p", "gt")
    check_kept([unit], {0: {"scene_id": 2, "obj_id": 1, "im_ids": [3, 8]}})
    with pytest.raises(OutputExists, match=r"finished group 0 holds scene 2, obj 1, images \[3, 9\] but the plan's "
                                           r"group 0 is scene 2, obj 1, images \[3, 8\]"):
        check_kept([unit], {0: {"scene_id": 2, "obj_id": 1, "im_ids": [3, 9]}})
    with pytest.raises(OutputExists, match="no such group"):
        check_kept([unit], {1: {"scene_id": 2, "obj_id": 1, "im_ids": [3, 8]}})
