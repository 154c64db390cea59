"""Exceptions that the CLI turns into one clear line and an exit code."""


class SweepLocError(Exception):
    """A problem the user can fix; `exit_code` 2 means bad usage or input, 1 a failed run."""

    exit_code = 1


class InputError(SweepLocError):
    """Bad input: a missing file, a malformed value, an invalid site pack."""

    exit_code = 2


class SiteError(InputError):
    """A site pack that does not load or validate; `problems` lists every issue found."""

    def __init__(self, path, problems):
        self.path = path
        self.problems = list(problems)
        first = self.problems[0] if self.problems else "unknown problem"
        more = f" (and {len(self.problems) - 1} more)" if len(self.problems) > 1 else ""
        super().__init__(f"{path} is invalid: {first}{more}")


class PluginError(SweepLocError):
    """A plugin that breaks the contract: a misspelt hook, a stage without a kind or name."""

    exit_code = 1


class StageContractError(PluginError):
    """A stage returned an artifact that lacks what the stages after it rely on."""
