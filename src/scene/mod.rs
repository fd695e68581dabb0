//! Scene loading: Mitsuba XML (0.6 and 3.x), OBJ, PLY and glTF/GLB into a plain triangle scene
//! with materials and the scene's own sensors, film and emitters. Feeds `render`.
