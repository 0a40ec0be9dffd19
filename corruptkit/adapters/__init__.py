"""Adapters to other augmentation libraries. Each one imports its library only when used, and a
missing library raises ImportError naming the extra to install:

- :mod:`corruptkit.adapters.albumentations`: ``Corrupt``, an albumentations transform
  (``pip install 'corruptkit[albumentations]'``).
- torch tensors: :func:`corruptkit.torch.corrupt_batch` and :class:`corruptkit.torch.Corrupt`.
"""
