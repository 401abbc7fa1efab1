"""The embedded simulator: scenes (procedural apartments, imported meshes and floor plans), the open3d
ray-cast renderer, the navigable grid with geodesics, motion and odometry, episodes and privileged labels."""
