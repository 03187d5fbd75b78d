"""Check docstring style with ament_pep257 in the numpydoc convention the code is written in.

ament's default convention demands D213 (summary on the second line), which contradicts
numpydoc; missing docstrings are ignored as in ament's convention.
"""

from ament_pep257.main import main
import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=['--convention', 'numpy',
                    '--add-ignore', 'D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106',
                    'D107', '--', '.'])
    assert rc == 0, 'Found code style errors / warnings'
