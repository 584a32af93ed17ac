"""roadside_perception.ground_truth."""
