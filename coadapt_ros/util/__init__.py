"""Helpers of every stage: files, JSON, validation, resampling, share files, BLAS."""
