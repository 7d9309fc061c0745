"""Error types shared by the core and its callers."""


class InputError(ValueError):
    """Bad input from outside (a file, a field, a value). The message is one line that
    names what is wrong, ready to print before a non-zero exit."""
