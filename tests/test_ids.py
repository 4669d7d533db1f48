"""Module ids: one pattern, anchored at both ends, used by structure files and the codec."""

import pytest

from vmcbraid.model import MODULE_ID_MAX_CHARS, ConfigError, Structure, check_module_id, is_module_id


@pytest.mark.parametrize("good", ["RPN1", "a", "M_2.b", "x" * MODULE_ID_MAX_CHARS])
def test_valid_ids(good):
    assert is_module_id(good)
    assert check_module_id(good) == good


@pytest.mark.parametrize(
    "bad",
    ["RPN1\n", "\nRPN1", "../pwned", "a/b", "1RPN", "RPN-1", "", " RPN1", "x" * (MODULE_ID_MAX_CHARS + 1), None, 7],
)
def test_invalid_ids_are_refused_with_the_rule(bad):
    assert not is_module_id(bad)
    with pytest.raises(ConfigError, match=r"--module: expected a module id \(a letter"):
        check_module_id(bad, key="--module")
    with pytest.raises(ConfigError):
        Structure().add_module(bad)
