"""Reading and writing the project's files: images, arrays, point clouds, all written atomically."""
