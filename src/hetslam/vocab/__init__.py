"""Bags of binary words for ORB descriptors (DBoW2 as ORB-SLAM2 uses it): vocabulary tree, TF-IDF
bags of words with the direct index, L1 scoring, and a fast versioned vocabulary file."""

from hetslam.vocab.errors import VocabularyError, VocabularyFileError
from hetslam.vocab.fileformat import (
    FORMAT_VERSION,
    default_vocabulary_path,
    load_default_vocabulary,
    load_vocabulary,
    save_vocabulary,
    vocabulary_from_bytes,
)
from hetslam.vocab.scoring import l1_score, score
from hetslam.vocab.training import kmajority, train_vocabulary
from hetslam.vocab.tree import DIRECT_INDEX_LEVEL, Vocabulary

__all__ = ["FORMAT_VERSION", "DIRECT_INDEX_LEVEL", "Vocabulary", "VocabularyError", "VocabularyFileError",
           "default_vocabulary_path", "kmajority", "l1_score", "load_default_vocabulary", "load_vocabulary",
           "save_vocabulary", "score", "train_vocabulary", "vocabulary_from_bytes"]
