"""The embedded synthetic world: procedural floor plans, a raycaster, a planner and instructions."""
