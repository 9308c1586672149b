"""`compare.tomlio.dumps`: the exact text of each kind of value, and every document read back by `tomllib` as
the same values (floats bit for bit, NaN and the infinities, escaped strings, nested lists, one level of
tables after the top-level keys)."""

import math
import tomllib

import pytest

from compare.tomlio import dumps


def test_the_text_of_each_kind_of_value():
    assert dumps({}) == "\n"
    assert dumps({"a": True, "b": False}) == "a = true\nb = false\n"
    assert dumps({"n": 3, "m": -7, "z": 0}) == "n = 3\nm = -7\nz = 0\n"
    assert dumps({"x": 0.1, "y": 1e-300, "w": -2.5, "v": 1.0}) == "x = 0.1\ny = 1e-300\nw = -2.5\nv = 1.0\n"
    assert dumps({"p": math.inf, "q": -math.inf, "r": math.nan}) == "p = inf\nq = -inf\nr = nan\n"
    assert dumps({"s": "plain"}) == 's = "plain"\n'
    assert dumps({"s": 'a "q" \\ b'}) == 's = "a \\"q\\" \\\\ b"\n'
    assert dumps({"l": [1, 2.5, True], "t": (1, 2), "e": []}) == "l = [1, 2.5, true]\nt = [1, 2]\ne = []\n"
    assert dumps({"m": [[1.0, 0.0], [0.0, 1.0]]}) == "m = [[1.0, 0.0], [0.0, 1.0]]\n"


def test_tables_come_after_the_top_level_keys():
    text = dumps({"t1": {"a": 1, "b": "x"}, "top": 2, "t2": {"c": [1.5]}, "last": False})
    assert text == 'top = 2\nlast = false\n\n[t1]\na = 1\nb = "x"\n\n[t2]\nc = [1.5]\n'


def test_bool_is_not_written_as_an_int():
    # bool is a subclass of int: it must be tested first
    assert dumps({"a": True}) == "a = true\n"
    assert tomllib.loads(dumps({"a": True}))["a"] is True


@pytest.mark.parametrize("bad", [None, {1, 2}, b"bytes", object(), [1, None]])
def test_what_toml_cannot_hold_is_refused_by_its_type(bad):
    with pytest.raises(TypeError) as info:
        dumps({"k": bad})
    name = type(bad).__name__ if not isinstance(bad, list) else "NoneType"
    assert str(info.value) == f"cannot write {name} to TOML"


def test_documents_read_back_as_the_same_values():
    floats = [0.1, 1 / 3, 2 ** -1074, 1.7976931348623157e308, -0.0, 123456789.123456789, 5e-324, 1e16, 25.0]
    doc = {"seed": 2 ** 63 - 1, "neg": -(2 ** 63), "f": floats, "s": 'quote " back \\ slash',
           "flags": [True, False], "nested": [[1, 2], [3.5, [4]]],
           "fleet": {"n_muav": 3, "v_max": 25.0, "pos": [[0.0, 1.5, 100.0], [2.0, -3.25, 100.0]], "name": "x"},
           "energy": {"b_max": 1e5, "inf": math.inf, "ninf": -math.inf, "on": True}}
    back = tomllib.loads(dumps(doc))
    assert back == doc
    assert [math.copysign(1, x) for x in back["f"]] == [math.copysign(1, x) for x in floats]     # -0.0 kept
    assert all(type(a) is type(b) for a, b in zip(back["f"], floats, strict=True))
    assert type(back["fleet"]["n_muav"]) is int and type(back["fleet"]["v_max"]) is float
    nan = tomllib.loads(dumps({"x": math.nan, "t": {"y": [math.nan, 1.0]}}))
    assert math.isnan(nan["x"]) and math.isnan(nan["t"]["y"][0]) and nan["t"]["y"][1] == 1.0


def test_the_scenario_file_reads_back_as_the_scenario():
    from ocp import Scenario
    from ocp.scenario import scenario_from_dict, scenario_to_dict

    sc = Scenario().replace(horizon=7, runs=3)
    doc = scenario_to_dict(sc)
    assert tomllib.loads(dumps(doc)) == doc
    assert scenario_from_dict(tomllib.loads(dumps(doc))) == sc
