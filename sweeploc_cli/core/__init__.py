"""The pipeline core: the stage contract, the plugin registry, the pipeline, the product store.

What a plugin needs is importable from here:

    from sweeploc_cli.core import Artifact, Setting, Stage, hookimpl
"""

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.core.settings import Setting
from sweeploc_cli.core.stage import INPUTS, KINDS, NEVER_DEFAULT, Artifact, Stage

__all__ = ["INPUTS", "KINDS", "NEVER_DEFAULT", "Artifact", "Setting", "Stage", "hookimpl"]
