"""Radio side of lawn-hil: UEs transmitting onboard.nr's SRS, the channel, the UAV antennas and the virtual Pluto."""
