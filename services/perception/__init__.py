"""perception: range image -> objects on the table, tracking, camera calibration (paper 2.2)."""
