from ament_pep257.main import main
import pytest

# The library follows Google docstrings (Args:/Returns:/Raises:), per ../shared/STYLE.md.
_LIBRARY = ['--convention', 'google', '--add-ignore', 'D105', 'D107', '--']
_TESTS = ['--convention', 'google', '--add-ignore', 'D100', 'D101', 'D102', 'D103', 'D105',
          'D107', '--']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257_library():
    assert main(argv=_LIBRARY + ['sparse_enhance']) == 0, 'Found docstring style errors'


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257_tests():
    assert main(argv=_TESTS + ['test']) == 0, 'Found docstring style errors'
