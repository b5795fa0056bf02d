# async_rig with every camera synchronised to the master clock (no phase offset, full rate,
# no dropout): the reference for identity and robot removal on the unsynchronised rig.
base: async_rig
name: async_rig_sync
description: async_rig's scene with all four cameras in sync (reference for async_rig)
cameras: {synchronised: true}
