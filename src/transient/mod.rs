//! Transient cubes after rendering: direct/indirect separation methods and the SPAD sensor
//! model. Reads the render layout of `render`, writes images that `pipeline` turns into datasets.
