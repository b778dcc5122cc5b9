"""``UsageError`` under its historical name: the same class as :class:`uav_errors.UsageError`.

New code imports it from :mod:`uav_errors`, which has no dependencies (importing this
module first imports :mod:`fdm`, which registers the gymnasium environment).
"""

from uav_errors import UsageError

__all__ = ["UsageError"]
