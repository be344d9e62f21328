"""One error hierarchy. Messages name the file or value at fault."""


class Real2SimError(Exception):
    """Base class of every error real2sim raises on purpose."""


class CaptureError(Real2SimError):
    """The capture directory is missing, unreadable or inconsistent (bad input: exit code 2)."""


class ReconstructionError(Real2SimError):
    """One object could not be reconstructed (reported; the rest of the scene is built)."""


class AssetError(Real2SimError):
    """A mesh could not be made watertight, decomposed or textured."""


class ExportError(Real2SimError):
    """Writing MJCF / USD failed."""


class BuildError(Real2SimError):
    """The scene as a whole could not be built (e.g. no object survived)."""


class SpecError(Real2SimError):
    """A synthetic-scene spec is missing or has a bad field (bad input: exit code 2)."""


class OutputError(Real2SimError):
    """The output location cannot be used: it holds files real2sim did not write, is the capture,
    or is not writable (bad input: exit code 2; nothing is touched)."""
