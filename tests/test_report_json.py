"""report.dumps_indented writes what json.dumps(indent=2) writes, byte for byte (analyze --json's text)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from collide.report import dumps_indented

_leaves = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text()
_docs = st.recursive(
    _leaves,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.tuples(inner, inner)
        | st.dictionaries(st.text() | st.integers() | st.floats() | st.booleans() | st.none(), inner, max_size=4)
    ),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None)
@given(_docs)
def test_same_text_as_json(doc):
    assert dumps_indented(doc) == json.dumps(doc, indent=2)


def test_numpy_scalars_and_refusals():
    doc = {"x": np.float64(1.5), "y": [np.float64("nan"), -0.0, 1e-320], "s": np.str_("é")}
    assert dumps_indented(doc) == json.dumps(doc, indent=2)
    for bad in ({"x": np.int64(3)}, {(1, 2): 3}, [object()]):
        with pytest.raises(TypeError):
            json.dumps(bad, indent=2)
        with pytest.raises(TypeError):
            dumps_indented(bad)
