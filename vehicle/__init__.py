"""vehicle: the fosmc-sitl process, a MAVLink 2 quadrotor that ground stations fly like PX4 SITL.

One module per MAVLink microservice over one connection core, as MAVSDK is organised:

    link.py           UDP links (PX4 ports), peers, budgets, framing, dispatch  -- the only sockets
    tcp_link.py       a Link whose peers are TCP connections (ArduPilot SITL's SERIAL0..2)
    signing.py        MAVLink 2 signing: key file, SETUP_SIGNING, timestamps, refusals
    ports.py          the port layout of instance N (PX4's for 0..9)
    swarm.py          --count N: N vehicles in one process on one clock
    commands.py       COMMAND_LONG / COMMAND_INT -> handlers, exactly one COMMAND_ACK each
    commander.py      arming, the intended mode, the one mode switch            -- the state machine
    nav/              one class per flight mode (takeoff, loiter, mission, land, rtl, offboard)
    failsafe.py       the failsafes as one pure function evaluate(inputs, params) -> Action
    land_detector.py  in the air or on the ground
    geofence.py       the fence list (polygons, circles) and PX4's distance limits from home
    failures.py       MAV_CMD_INJECT_FAILURE (motor, battery, GPS), gated by SYS_FAILURE_EN
    offboard.py       SET_POSITION_TARGET_LOCAL_NED -> a reference
    telemetry.py      streams at PX4 rates in simulated time, message intervals, AUTOPILOT_VERSION
    stream_rates.py   ArduPilot's SRn_* stream rates and REQUEST_DATA_STREAM (ardupilot personality)
    personality.py    PX4 or ArduCopter on the wire: modes, parameter names, streams, ports
    params.py         the parameter protocol over a typed table (param_defs.py: the table itself)
    missions.py       the mission protocol (store and transfer) and the mission runner
    jumps.py          DO_JUMP rules, shared with the ground tools
    limits.py         range limits, the lat/lon check, the force-arm code
    battery.py        the simulated battery (PX4 SITL's)
    clock.py          simulated time and its pacing against the wall clock
    frames.py         the paper's ENU/FLU <-> MAVLink NED/FRD and WGS-84     -- the only converter
    plant.py          the one seam to the science (fosmc_sitl.sim.ClosedLoop)
    state.py          NedState, Reference, Actuators: the data passed between modules
    logs.py           --log-dir files (.tlog, onboard .npz)
    app.py            wiring and the paced loop; __main__.py the command line (fosmc-sitl)
"""
