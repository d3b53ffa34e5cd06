"""Choreo's live chain: audio in -> causal mel + online beats -> dance model -> renderer and OSC."""
