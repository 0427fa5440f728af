"""The committed generated kernels are exactly what the sympy model generates now."""

from hpea_analysis.model.codegen import GENERATED_PATH, LAWS_PATH, generate, generate_laws


def test_generated_module_is_current():
    # if this fails: the sympy model changed; run `make codegen` and commit the result
    assert GENERATED_PATH.read_text(encoding="utf-8") == generate()


def test_generated_laws_module_is_current():
    # if this fails: a law (20)-(22) changed in the sympy model; run `make codegen` and commit
    assert LAWS_PATH.read_text(encoding="utf-8") == generate_laws()
