"""The dataset registry: entries, object names and the stratified subset."""

import pytest

from minireg.data.datasets import (
    DATASETS,
    first_per_object,
    get_dataset,
    repeat_objects,
    spread_per_object,
)


def _samples(ids):
    return [{"obj_id": o, "i": i} for i, o in enumerate(ids)]


def test_first_per_object_keeps_every_object_in_order():
    samples = _samples([1, 1, 1, 1, 2, 2, 3, 1, 3, 3, 3])
    kept = first_per_object(samples, 2)
    assert [s["i"] for s in kept] == [0, 1, 4, 5, 6, 8]
    assert first_per_object(samples, None) == samples
    assert first_per_object(samples, 100) == samples


def test_spread_per_object_covers_each_objects_whole_list_in_order():
    samples = _samples([1] * 10 + [2, 2, 3] + [1] * 10)  # object 1: 20 samples, in two runs
    kept = spread_per_object(samples, 4)
    # object 1's 20 positions 0-9 and 13-22: every fifth from its 3rd (2, 7, 12, 17 of 20)
    assert [s["i"] for s in kept] == [2, 7, 10, 11, 12, 15, 20]
    assert spread_per_object(samples, None) == samples
    assert spread_per_object(samples, 100) == samples
    one = spread_per_object(_samples([5] * 7), 1)
    assert [s["i"] for s in one] == [3]  # the middle one


@pytest.mark.parametrize("subset", [first_per_object, spread_per_object])
@pytest.mark.parametrize("n", [0, -1, 2.5, True, "3"])
def test_a_per_object_subset_rejects_a_bad_count(subset, n):
    with pytest.raises(ValueError, match="samples per object"):
        subset(_samples([1, 2]), n)


def test_repeat_objects_lists_an_objects_pairs_k_times_in_order():
    samples = _samples([1, 2, 1, 3])
    listed = repeat_objects(samples, {2: 3, 3: 1})
    assert [s["i"] for s in listed] == [0, 1, 1, 1, 2, 3]
    assert listed[1] is samples[1]  # the same pairs: the dataset draws fresh points per copy
    assert repeat_objects(samples, {}) == samples


def test_repeat_objects_names_a_missing_object_and_a_bad_count():
    with pytest.raises(ValueError, match=r"object 7 has no pairs here \(objects present: \[1, 2\]\)"):
        repeat_objects(_samples([1, 2]), {7: 2})
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="copies of object 1"):
            repeat_objects(_samples([1, 2]), {1: bad})


def test_entries_name_their_objects():
    assert get_dataset("tudl").objects == {1: "dragon", 2: "frog", 3: "watering can"}
    assert get_dataset("lmo").objects[12] == "holepuncher"
    assert get_dataset("lmo").objects == get_dataset("lm").objects  # LM-O uses LM's objects
    assert get_dataset("synth").objects == {}  # minireg-synth's stamp names its objects
    assert all(entry.name == key for key, entry in DATASETS.items())


def test_only_a_render_has_a_widened_copy(tmp_path):
    from minireg.data.datasets import RENDERS, WIDE_RENDERS

    assert set(WIDE_RENDERS) <= set(RENDERS)
    assert {RENDERS[w] for w in WIDE_RENDERS} == {"tudl", "lmo"}
    with pytest.raises(ValueError, match="only the BOP renders have a widened copy"):
        get_dataset("tudl").pairs("train", root=tmp_path, wide=True)
    with pytest.raises(ValueError, match="minireg-synth"):
        get_dataset("synth").pairs("train", wide=True)
