"""User-facing errors: the CLI turns these into one line on stderr and exit code 2."""


class SkyharvestError(Exception):
    """An input problem the user can fix; its message is a single line."""


class ScenarioError(SkyharvestError):
    """A scenario or city file that breaks the model contract."""


class LearningError(SkyharvestError):
    """Measurements that cannot support channel learning or localization."""
