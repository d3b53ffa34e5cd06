"""OSC outputs and inputs of Choreo: the per-frame feed to stage tools and the control listener.

The address tables live in `realtime.osc.schema` (`python -m realtime.osc.schema` prints them).
Engine use, once per output frame:

    feed = OscFeed(["127.0.0.1:9000"], "flat")             # realtime.osc.sender
    control = ControlListener(port=9001)                    # realtime.osc.control
    state = ControlState()
    ...
    state.update(control.poll())                            # never blocks, bounded work
    feed.process(FeedFrame(index, time, pose, beat, phase, tempo, state.style))
"""
from realtime.osc.control import ControlCommand, ControlListener, ControlState
from realtime.osc.schema import BeatEvent, FeedFrame
from realtime.osc.sender import OscFeed

__all__ = ["BeatEvent", "ControlCommand", "ControlListener", "ControlState", "FeedFrame", "OscFeed"]
