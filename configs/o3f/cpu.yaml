# CPU preset: the authors' 2 cm voxels (25 x 35 x 17), ~8x cheaper for the Conv3d encoder than the
# paper's 1 cm (docs/design.md "Hardware"); everything else as default.yaml.
defaults:
  - default
  - _self_

oet:
  voxel_size: 0.02        # authors' code (docs/sources.md "Object encoding tensor")
