"""Errors raised by hetslam.vocab."""

from hetslam.errors import HetslamError


class VocabularyError(HetslamError):
    """Bad input to vocabulary training, transform or scoring (shape, dtype, parameter out of range)."""


class VocabularyFileError(VocabularyError):
    """A vocabulary file is missing, truncated, corrupt, of another format or of an unsupported version.
    The message names the file and what is wrong with it."""
