"""What every layer shares: the user-facing error, atomic file writes, JSON files, the clock.

Standard library only, and importing nothing of teelab: ``model/``, ``db/``, ``labeller/``
and ``app/`` may all import it without bending the layering of DESIGN section 1.
"""
