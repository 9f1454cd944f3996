"""linkvla.bridge: zenoh in and out, CAN out to a vehicle controller (needs the `bridge` extra).

Nothing here yet: the service arrives with the bridge issue. The package exists so the layout and the
`bridge` extra are fixed from the start.
"""
