"""The ``uav-companion`` application: the command line over the four packages.

``app.cli`` dispatches the subcommands (each owned by the package it drives); ``app.fly``
is ``uav-companion fly``, which flies a mission with :mod:`mission` and, without
``--connect``, runs the simulated vehicle (``uav-companion sim``) as a child process
(:mod:`app.child_sim`). :mod:`mission` itself reaches the vehicle only over MAVLink.
"""
