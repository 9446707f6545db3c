"""floorloop.host."""
