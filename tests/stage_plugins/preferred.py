"""filter=test-preferred declares a preference above every built-in filter; filter=test-never
declares a negative one."""

from sweeploc_cli.core import NEVER_DEFAULT, Stage, hookimpl


class PreferredFilter(Stage):
    kind, name, preference = "filter", "test-preferred", 1000


class NeverDefaultFilter(Stage):
    kind, name, preference = "filter", "aaa-test-never", NEVER_DEFAULT


@hookimpl
def sweeploc_register_stages(register):
    register(PreferredFilter)
    register(NeverDefaultFilter)
