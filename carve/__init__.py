"""carve: cameras, capture folders and the voxel visual hull (shape from silhouette) on XLA."""
