"""floorloop.tools."""
