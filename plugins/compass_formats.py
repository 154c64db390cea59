"""The built-in compass-log formats, registered through the hook like any plugin's."""

from sweeploc_cli.compass import BUILTIN_FORMATS
from sweeploc_cli.hookspecs import hookimpl


@hookimpl
def sweeploc_register_compass_formats(register):
    for fmt in BUILTIN_FORMATS:
        register(fmt)
