"""guide: goal-initialized visual navigation (GUIDE) for the DeepRobotics Lite3 quadruped.

Train, evaluate and deploy policies that reach a target given once, at t = 0, through clutter
and perfect mazes from raw depth frames and proprioception alone.
"""

__version__ = "0.1.0"
