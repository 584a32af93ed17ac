"""roadside_msgs_py: vehicle-state messages for V2I consumers (filled by the node issue)."""
