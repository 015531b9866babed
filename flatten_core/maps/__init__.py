"""Initial planar maps: the fixed circle and the dynamic virtual boundary
(:mod:`.boundary`), their convex-combination weights (:mod:`.weights`) and the Laplacian one
patch's maps share (:mod:`.patch_system`), and the free-boundary least-squares conformal
map (:mod:`.lscm`)."""
