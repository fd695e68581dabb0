//! The transient path tracer: BVH ray casting, next-event estimation toward the pulsed source,
//! per-bounce time-resolved histograms. Consumes `scene`, writes the per-view render layout that
//! `transient` reads.
