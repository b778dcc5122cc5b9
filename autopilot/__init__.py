"""The simulated vehicle as a PX4-compatible MAVLink 2 endpoint (``uav-companion sim``).

The vehicle (JSBSim F450 or the kinematic multirotor) flies in a city world with nine
horizontal range finders, noisy GPS/compass/gyro and a Kalman estimate, and speaks MAVLink
2 (``common`` dialect) as PX4 SITL does: system 1, component 1, ``MAV_AUTOPILOT_PX4``,
``MAV_TYPE_QUADROTOR``, PX4 custom modes. MAVSDK 4.1, QGroundControl and MAVProxy treat it
as a PX4 vehicle.

Starting it
-----------
Command line (blocks until Ctrl-C or ``--duration`` seconds of simulated time)::

    uav-companion sim --world IV --seed 7 [--geojson FILE] [--home LAT,LON]
        [--fdm jsbsim|kinematic] [--speedup 1]
        [--gcs udpout:127.0.0.1:14550] [--companion udpout:127.0.0.1:14540]
        [--link SPEC ...] [--tlog FILE | --no-tlog] [--signing-key FILE] [--duration S]

From Python (tests, the companion's tests)::

    from autopilot.sitl import SitlConfig, start_sitl_thread, run_sitl
    cfg = SitlConfig(fdm="kinematic", speedup=10, links=("udpout:127.0.0.1:PORT",))
    thread, stop_event, sitl = start_sitl_thread(cfg)   # returns once READY
    ...                                                  # MAVSDK: udpin://0.0.0.0:PORT
    stop_event.set(); thread.join()

or ``run_sitl(cfg, stop_event)`` in a thread/process of your own. ``sitl.endpoint`` and
``sitl.vehicle`` give tests the protocol state and the ground truth.

Ports and links
---------------
Each peer gets its own link; telemetry goes to every link, replies to the link that asked.
Defaults are the PX4 SITL conventions: ground station ``udpout:127.0.0.1:14550`` and
companion/offboard API ``udpout:127.0.0.1:14540`` (the vehicle sends there from an
ephemeral loopback port and answers whatever comes back; connect MAVSDK with
``udpin://0.0.0.0:14540``). ``udpin:HOST:PORT``, ``tcpin:HOST:PORT`` and
``tcpout:HOST:PORT`` work too; HOST must be loopback. ``--gcs none`` / ``--companion none``
drop a link.

What it prints
--------------
``READY ports=P1,P2`` once the links are open (the vehicle's local ports, in link order),
then one status line per wall-clock second::

    t=   12.34s mode=Offboard armed=yes N=  -401.3 E=   165.3 alt=  10.0m nearest= 11.6m

(JSBSim's C++ library prints a few "Failed to tie property" lines at load; ignore them.)

World, home and frames
----------------------
The world is ``fdm.geojson.load_world(spec, numpy.random.default_rng(seed))`` (``spec``
= ``--geojson`` or ``--world``), exactly what a companion must load to see the same
city. World north_m = east_m = 0 is ``World.origin_lat_deg/lon_deg``. ``--home LAT,LON``
must lie inside the world and at least 1 m from any building (else UsageError); without it
home is drawn deterministically from the seed (``fdm.cities.sample_mission``, 10 m clear).
GLOBAL_POSITION_INT / HOME_POSITION carry WGS84 (ground at 488 m AMSL). As in PX4, the
MAVLink local frame (LOCAL_POSITION_NED, offboard position setpoints) has its origin at
home, not at the world origin.

Behaviour (see the module docs for details)
-------------------------------------------
* Commands: ARM_DISARM (pre-arm: estimator converged, GPS, home; force-disarm in the air
  terminates the flight), NAV_TAKEOFF (p7 = altitude in metres *above home*; NaN →
  ``MIS_TAKEOFF_ALT``), NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_SET_MODE (Hold, Takeoff,
  Mission, RTL, Land, Offboard), MISSION_START, DO_SET_MISSION_CURRENT, DO_CHANGE_SPEED,
  DO_REPOSITION, SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES,
  GET_HOME_POSITION, PREFLIGHT_REBOOT_SHUTDOWN (p1=1; clears a crash), DO_FLIGHTTERMINATION.
  Results: ACCEPTED; TEMPORARILY_REJECTED when the vehicle's state forbids it now (not
  armed, no setpoints, crashed...); DENIED for bad parameters; UNSUPPORTED for anything
  else. A STATUSTEXT says why.
* Offboard: SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED or BODY_NED; velocity+yaw or
  position+yaw). Switching needs a setpoint younger than max(COM_OF_LOSS_T, 0.5 s).
  Setpoints older than ``COM_OF_LOSS_T`` (vehicle time, as PX4) trigger ``COM_OBL_RC_ACT``
  (3 RTL, 4 Land, anything else Hold), announced by STATUSTEXT.
* RTL climbs to ``RTL_RETURN_ALT`` (when lower), flies home at ``MPC_XY_CRUISE``, lands;
  after landing the vehicle disarms (``COM_DISARM_LAND``) and returns to Hold.
* Mission: upload/download/clear/set-current (MISSION_ITEM_INT, legacy MISSION_ITEM too);
  after an upload or clear the other links get an unsolicited MISSION_ACK (MAVSDK's
  mission-changed). Mission mode flies NAV_TAKEOFF/WAYPOINT/LOITER_UNLIM/LAND/RTL items in
  straight lines at each item's altitude, no obstacle avoidance.
* Safety: touching a building → crashed (STATUSTEXT CRITICAL, disarmed, MAV_STATE_EMERGENCY,
  the vehicle drops to the ground; arming refused until a reboot command). Geofence: the
  world bounds plus ``GF_MAX_HOR_DIST``/``GF_MAX_VER_DIST``; action ``GF_ACTION``.
* Time: flight behaviour runs in simulated time; offboard loss, heartbeat loss
  (``NAV_DLL_ACT``), retransmissions and the heartbeat itself in wall time, so watchdogs work
  at any speedup. Telemetry streams run at the faster of their rate in simulated time (as
  PX4 in lockstep SITL: a companion gets the same telemetry per simulated second at any
  speed-up) and in wall time, capped at 200 Hz per stream on the wall clock; an unpaced run
  (``--speedup 0``) keeps wall rates.
* Signing (``--signing-key``, 32 raw bytes or 64 hex chars): outgoing frames are signed;
  unsigned (except HEARTBEAT) or wrongly signed frames are dropped and counted
  (``sitl.links[i].stats.bad_signature``).
* Every session writes a .tlog (default ``sim-SEED.tlog`` in the working directory).

Modules: :mod:`autopilot.modes`, :mod:`autopilot.params`, :mod:`autopilot.protocol`
(the pure core, composed of :mod:`autopilot.commander`, :mod:`autopilot.navigator`,
:mod:`autopilot.offboard`, :mod:`autopilot.reports`, :mod:`autopilot.failsafe` and
:mod:`autopilot.param_protocol` over :mod:`autopilot.status`), :mod:`autopilot.mission`,
:mod:`autopilot.telemetry`, :mod:`autopilot.snapshot`, :mod:`autopilot.transport` (the only
socket code), :mod:`autopilot.tlog`, :mod:`autopilot.sitl`, :mod:`autopilot.cli`.
"""

#: The flight models ``uav-companion sim`` offers (``SitlConfig.fdm``).
FDM_CHOICES = ("jsbsim", "kinematic")
