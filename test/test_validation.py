"""Tests of the shared input checks (validation) and the atomic writes (fileio)."""

import os

import numpy as np
import pytest

from coadapt_ros.util import fileio
from coadapt_ros.util.fileio import atomic_write_bytes, atomic_write_text
from coadapt_ros.util.validation import finite_float, finite_rows, finite_vector


@pytest.mark.parametrize('value, message', [
    (True, 'must be a number'), (np.bool_(True), 'must be a number'),
    (None, 'must be a number'), ('far', 'must be a number'), (1j, 'must be a number'),
    (np.array([2.0]), 'must be a number'), (float('nan'), 'must be finite'),
    (float('-inf'), 'must be finite'),
])
def test_finite_float_names_the_value(value, message):
    with pytest.raises(ValueError, match=f'length {message}'):
        finite_float(value, 'length')


@pytest.mark.parametrize('value, message', [
    ([1.0, 2.0], r'shape \(3,\)'), ([[1.0, 2.0, 3.0]], r'shape \(3,\)'),
    ([1.0, np.nan, 3.0], 'NaN or inf'), ({'x': 1.0}, '3 numbers'),
    ([1j, 0, 0], '3 numbers'), ([10 ** 400, 0, 0], '3 numbers'), ([], r'shape \(3,\)'),
])
def test_finite_vector_names_the_value(value, message):
    with pytest.raises(ValueError, match=message) as error:
        finite_vector(value, 3, 'centre')
    assert str(error.value).startswith('centre ')


def test_finite_vector_copies_and_is_read_only():
    given = np.array([1, 2, 3])
    given.setflags(write=False)
    out = finite_vector(given, 3, 'v')
    assert out.dtype == float and not out.flags.writeable
    assert finite_vector([[1, 2, 3]], 3, 'v', flatten=True).tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize('write, data, message', [
    (atomic_write_bytes, 'text', 'needs bytes, got str'),
    (atomic_write_text, b'bytes', 'needs a str, got bytes'),
    (atomic_write_text, None, 'needs a str, got NoneType'),
])
def test_atomic_writes_refuse_the_wrong_type_and_keep_the_old_file(tmp_path, write, data,
                                                                   message):
    path = tmp_path / 'data.txt'
    path.write_text('old')
    with pytest.raises(ValueError, match=message):
        write(path, data)
    assert path.read_text() == 'old' and os.listdir(tmp_path) == ['data.txt']


def test_failed_atomic_writes_leave_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / 'data.txt'
    path.write_text('old')
    with pytest.raises(UnicodeEncodeError):
        atomic_write_text(path, '\udcff')
    with pytest.raises(ValueError, match='is a folder'):
        atomic_write_bytes(tmp_path, b'new')
    with pytest.raises(FileNotFoundError):
        atomic_write_bytes(tmp_path / 'missing' / 'data.txt', b'new')

    def crash(source, target):
        raise KeyboardInterrupt   # interrupted between the write and the rename

    monkeypatch.setattr(fileio.os, 'replace', crash)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(path, b'new')
    monkeypatch.undo()
    assert path.read_text() == 'old' and os.listdir(tmp_path) == ['data.txt']
    atomic_write_text(path, 'new\r\n')
    assert path.read_bytes() == b'new\r\n'


@pytest.mark.parametrize('value, message', [
    ('abc', r'must be a \(N, 3\) array of numbers'), ([[1, 2, 3], [4, 5]], r'must be a \(N, 3\)'),
    (np.zeros((1, 3)), r'shape \(N >= 2, 3\), got \(1, 3\)'),
    (np.zeros(3), r'shape \(N >= 2, 3\), got \(3,\)'),
    (np.zeros((4, 2)), r'got \(4, 2\)'), (np.full((4, 3), np.inf), 'contains NaN or inf'),
])
def test_finite_rows_names_the_problem(value, message):
    with pytest.raises(ValueError, match=f'path .*{message}'):
        finite_rows(value, 3, 'path', min_rows=2)


def test_finite_rows_returns_a_new_float_array():
    given = np.arange(6).reshape(2, 3)
    given.setflags(write=False)
    rows = finite_rows(given, 3, 'path')
    assert rows.dtype == float and rows.tolist() == given.tolist()
    rows[0, 0] = 9.0   # a copy: the caller's array is untouched
    assert given[0, 0] == 0
