"""The engine: scenes, meshes, the model that assembles the force terms a scene needs,
the Stokeslet paths, the integrators and the stepping engine. No files: io is a layer above."""
