//! A CPU radiance field in the design of Instant-NGP (hash encoding, tiny MLPs, occupancy grid),
//! forward and backward by hand. Trains on NeRF-synthetic style datasets.
