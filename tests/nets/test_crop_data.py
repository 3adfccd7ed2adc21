"""mirefine.nets.crop_data: a crop validates in every run that holds it."""
import numpy as np

from mirefine.nets.crop_data import load_crops


def test_a_crop_validates_in_every_run_that_holds_it(tiny_data):
    """The split key is the crop's own (synth seed, object, shard, index), not its position in one
    run's data: a later stage with another folder mix never validates on crops it trained on."""
    from mirefine.nets.crop_data import validation_split

    both, one = load_crops(tiny_data), load_crops(tiny_data[1:])          # obj 1 + obj 9, obj 9 alone
    np.testing.assert_array_equal(both.split_key[both.folder == 1], one.split_key)
    assert len(set(both.split_key.tolist())) == len(both)                # every crop its own key
    t = float(np.sort(one.split_key)[1])                                 # obj 9: one crop below, two above
    val_one = set(validation_split(one, t)[0].tolist())
    val_both, train_both = validation_split(both, t)
    offset = int((both.folder == 0).sum())
    assert {i - offset for i in val_both if i >= offset} == val_one and len(val_one) == 1
    assert set(val_both.tolist()).isdisjoint(train_both.tolist()) and len(val_both) + len(train_both) == len(both)
