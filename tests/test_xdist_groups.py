"""tests/conftest.py's grouping rule: a test that uses a module-scoped fixture is marked to run on
one xdist process with the others of its module; a test without one, or with only a fixture
that patches, is left free."""

import pytest


@pytest.fixture(scope="module")
def built_once():
    return object()


def test_a_module_fixture_puts_the_test_in_its_modules_group(request, built_once):
    mark = request.node.get_closest_marker("xdist_group")
    assert mark is not None and mark.args == (request.node.module.__name__,)
    assert mark.args[0].endswith("test_xdist_groups")


def test_a_test_without_one_is_free(request):
    assert request.node.get_closest_marker("xdist_group") is None


def test_a_patching_module_fixture_leaves_the_test_free(request, cached_pressure_laws):
    assert request.node.get_closest_marker("xdist_group") is None
