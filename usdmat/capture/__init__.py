"""Capture: the Scan object, scanner profiles, USB discovery and SANE acquisition."""
