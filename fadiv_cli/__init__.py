"""fadiv: fly-through videos from two or three posed photos with FaDIV-Syn."""

__version__ = "0.1.0"
