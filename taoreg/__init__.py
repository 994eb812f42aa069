"""taoreg: physically-based deformable registration of segmented medical images (PETSc/TAO)."""
__version__ = "0.1.0"
