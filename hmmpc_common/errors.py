"""Domain exceptions shared by the bridge and (re-exported) by the controller package."""


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    The message always names the key, the offending value and what is allowed.
    """
