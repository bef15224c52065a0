import pytest


@pytest.mark.parametrize("tilt, way", [(90, "neither"), (46, "neither"), (44, "up"), (3, "up"), (134, "neither"),
                                       (136, "over"), (178, "over")])
def test_which_way_a_lying_object_was_turned(load_benchmark, tilt, way):
    assert load_benchmark("upright_turn").way_turned(tilt) == way
