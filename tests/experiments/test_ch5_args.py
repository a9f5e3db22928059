"""ch5-obstacle's --configs: the (P, i) policies to run, parsed before any work."""

import argparse

import pytest

from experiments.ch5_obstacle import CONFIGS, _config, add_arguments


def test_configs_parse_and_reject_bad_values():
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args([]).configs is None                      # the thesis' three
    assert p.parse_args(["--configs", "40,3", "8,1"]).configs == [(40, 3), (8, 1)]
    assert _config("10,2") in CONFIGS
    for bad in ("40", "40,3,1", "a,b", "0,3", "40,-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            _config(bad)
