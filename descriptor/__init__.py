"""descriptor: the cylindrical volume descriptor and its batched azimuth rotations."""
