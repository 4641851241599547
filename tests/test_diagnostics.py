"""Tests of agents.diagnostics: the filter's counters as a finite vector and a dict."""

import numpy as np

from agents.diagnostics import FilterDiagnostics


def test_diagnostics_vector_is_finite_from_the_start():
    d = FilterDiagnostics()
    assert d.as_array().shape == (len(FilterDiagnostics.field_names()),)
    assert np.all(np.isfinite(d.as_array()))
    assert set(d.as_dict()) == set(FilterDiagnostics.field_names())
