//! Reconstruction pipeline: decode, triangulate, fill holes, build meshes, write capture outputs
