"""Object assets (meshes, collision primitives, mass, licence) and procedural furnished rooms."""
