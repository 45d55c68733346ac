"""Host-side grasp planners (seed 000, section V). Firmware never imports these: the benches
hand their results to firmware through its config."""
