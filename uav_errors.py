"""The one exception type for bad user input (files, options, configs).

Raise ``UsageError`` with a one-line message that names the file/field/option and what is
allowed; the CLI prints it as ``uav-companion: error: <message>`` and exits with code 2,
never with a traceback.

This module imports nothing, so the command line, the transport and every package can
use it without loading the packages around it (``import fdm`` registers the gymnasium
environment, which imports gymnasium). ``fdm.errors.UsageError`` is the same class.
"""


class UsageError(Exception):
    """Bad input from the user: a clear one-line message, exit code 2."""
