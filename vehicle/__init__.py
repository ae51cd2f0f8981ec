"""vehicle: the fosmc-sitl process, a MAVLink 2 quadrotor that ground stations fly like PX4 SITL.

One module per MAVLink microservice over one connection core, as MAVSDK is organised:

    link.py        UDP links (PX4 ports), peers, budgets, framing, dispatch  -- the only sockets
    signing.py     MAVLink 2 signing: key file, SETUP_SIGNING, timestamps, refusals
    commands.py    COMMAND_LONG / COMMAND_INT -> handlers, exactly one COMMAND_ACK each
    commander.py   arming, PX4 modes, failsafes, landed detection            -- the state machine
    offboard.py    SET_POSITION_TARGET_LOCAL_NED -> a reference
    telemetry.py   streams at PX4 rates in simulated time, message intervals, AUTOPILOT_VERSION
    params.py      the parameter protocol over a typed table (param_defs.py: the table itself)
    missions.py    the mission protocol (transfers wired; flying AUTO.MISSION comes later)
    clock.py       simulated time and its pacing against the wall clock
    frames.py      the paper's ENU/FLU <-> MAVLink NED/FRD and WGS-84     -- the only converter
    plant.py       the one seam to the science (fosmc_sitl.sim.ClosedLoop)
    logs.py        --log-dir files (.tlog, onboard .npz)
    app.py         wiring and the paced loop; __main__.py the command line (fosmc-sitl)
"""
