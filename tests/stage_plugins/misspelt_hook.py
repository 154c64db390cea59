"""A plugin whose hook name is misspelt: pluggy's check_pending must catch it."""

from sweeploc_cli.core import hookimpl


@hookimpl
def sweeploc_register_stage(register):  # missing "s": no such hook
    raise AssertionError("never called")
