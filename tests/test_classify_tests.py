"""The rules of benchmarks/classify_tests.py (the count docs/architecture.md quotes) on small test sources."""
from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "classify_tests.py"


def load():
    spec = importlib.util.spec_from_file_location("classify_tests", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def classify_source(module, source: str) -> dict:
    tree = ast.parse(source)
    defs, imports = module.functions(tree), module.imported_names(tree)
    found = {}
    for name in defs:
        if name.startswith("test_"):
            text, words, called = module.text_of(name, defs, source)
            found[name] = module.classify(text, {imports[n] for n in called if n in imports}, words)[0]
    return found


def test_the_rules_read_words_not_values_and_calls_not_constants_and_every_override_names_a_test():
    classify_tests = load()
    source = '''
from scipy.constants import mu_0
from scipy.special import zeta
from omm_magnets import precision

def test_refused_value():
    precision.parse("quad")                 # a value the test passes: no marker

def test_split_marker():
    """Against the finite
    differences of the energy."""

def test_split_comment():
    # the closed
    # form
    pass

def test_constant_only():
    assert 4e-7 * 3.14159 == mu_0 or True

def test_calls_scipy():
    assert zeta(3) > 1

def test_second():
    assert native_run() == custom_baoab_run()
'''
    found = classify_source(classify_tests, source)
    assert found == {"test_refused_value": "behaviour", "test_split_marker": "truth", "test_split_comment": "truth",
                     "test_constant_only": "behaviour", "test_calls_scipy": "truth", "test_second": "second"}
    # an override that names no test (renamed, removed) would silently count nothing: each names one that exists
    for key, (kind, reason) in classify_tests.OVERRIDES.items():
        file, name = key.split("::")
        tree = ast.parse((classify_tests.TESTS / file).read_text())
        assert name in classify_tests.functions(tree), key
        assert kind in ("truth", "second", "behaviour") and reason
