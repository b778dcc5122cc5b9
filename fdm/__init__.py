"""The simulated world and vehicle of uav-companion.

Importing ``fdm`` registers the gymnasium environment ``uav_companion/CityNav-v0``, so a
fresh interpreter can run ``gymnasium.make("fdm:uav_companion/CityNav-v0", world="IV")``.
"""

from fdm.registration import register_envs

register_envs()
