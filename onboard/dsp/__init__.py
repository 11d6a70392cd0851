"""Onboard signal processing: channelise, synchronise, identify, track (paper §IV-A to §IV-D)."""
