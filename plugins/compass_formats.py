"""The built-in compass-log formats, registered through the hook like any plugin's."""

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.models.compass import BUILTIN_FORMATS


@hookimpl
def sweeploc_register_compass_formats(register):
    for fmt in BUILTIN_FORMATS:
        register(fmt)
