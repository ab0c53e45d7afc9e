//! `fresh-geometry`: the fusion half of the FRESH pipeline.
