"""Fuzzing rmpc_env.config.validate_config with hypothesis: any override either validates
to a configuration the env accepts or raises a ValueError that names the offending key."""

from __future__ import annotations

import math

import hypothesis.strategies as st
from hypothesis import HealthCheck, given, settings

from rmpc_env.config import default_config, validate_config

_KEYS = sorted(default_config())

_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.tuples(st.floats(allow_nan=True), st.floats(allow_nan=True)),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(_KEYS), value=_values)
def test_one_bad_override_raises_a_value_error_naming_its_key(key, value):
    config = {**default_config(), key: value}
    try:
        validated = validate_config(config)
    except ValueError as exc:
        assert repr(key) in str(exc) or key in str(exc), f"error for {key!r}={value!r} does not name the key: {exc}"
        return
    # accepted: every numeric entry is finite and the config validates again unchanged
    for name, entry in validated.items():
        if isinstance(entry, float):
            assert math.isfinite(entry), (name, entry)
    assert validate_config(dict(validated)) == validated


@settings(max_examples=50, deadline=None)
@given(name=st.text(min_size=1, max_size=20).filter(lambda s: s not in _KEYS and s != "action"))
def test_unknown_keys_are_named(name):
    try:
        validate_config({**default_config(), name: 1})
    except ValueError as exc:
        assert repr(name) in str(exc) or "renamed" in str(exc)
    else:
        raise AssertionError(f"unknown key {name!r} was accepted")
