"""OSC outputs and inputs of Choreo: the per-frame feed to stage tools and the control listener.

The address tables live in `realtime.osc.schema`.
"""
