"""The template's own tests: plain pytest, through pliant.testing (the plugin's own code path)."""

import pytest

from pliant import ConfigError
from pliant.messages import Wrench
from pliant.testing import StageUnderTest

from wrench_gain import WrenchGain


def test_scales_a_fresh_wrench_and_leaves_a_stale_one_alone():
    t = StageUnderTest(WrenchGain, config={"gain": 2.0})
    t.set_input("wrench", Wrench(force=(1.0, -2.0, 3.0)))
    t.step()
    assert list(t.output("wrench").force) == [2.0, -4.0, 6.0]
    t.step()  # not set again: a tick old now
    assert t.output("wrench") is None


def test_refuses_a_gain_out_of_range_naming_it():
    with pytest.raises(ConfigError) as e:
        StageUnderTest(WrenchGain, config={"gain": 1000.0})
    assert e.value.key == "gain"
    with pytest.raises(ConfigError) as e:
        StageUnderTest(WrenchGain, config={"gian": 2.0})
    assert e.value.key == "gian"
