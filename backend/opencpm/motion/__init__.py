"""Pure motion library: geometry, kinematics, movements, G-code, limit proof, planner.

No I/O, no FastAPI, no database: everything here is a function of its arguments, so it can be
tested and benchmarked on its own and reused by the API, the CLI and the device layer.
"""
