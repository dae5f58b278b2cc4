"""What vision policies see: colored point clouds (numpy only) and camera frames."""
