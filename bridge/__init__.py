"""linkvla.bridge: the planner as a service (needs the `bridge` extra: eclipse-zenoh, python-can, cantools, rosbags).

    service.py    `linkvla-run --zenoh`: frames and inputs in over zenoh, plans out over zenoh and CAN
    payloads.py   frame formats in (JPEG, PNG, raw BGR, ROS CompressedImage CDR); plan formats out
    canbus.py     the DBC in assets/, E2E-protected frames, the sender thread (heartbeat, INVALID on deadline)
    can_check.py  check and reassemble plans from CAN frames (`linkvla-can-dump`, apps/can_dump.py)
    link_options.py  the zenoh and CAN options, and the flags every command that talks them shares
"""
