"""floorloop.sim_bridge."""
