//! commonrep-model: the Burn modules of commonrep (CR generators, Double Siamese, Common Edges,
//! losses).
//!
//! Status: not built yet. This crate only fixes the Burn dependency (0.22.1 with the flex,
//! ndarray and wgpu backends); the networks of DESIGN section 4 arrive with the training issue.
