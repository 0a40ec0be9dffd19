"""Parquet shards of corrupted data (SPEC section 7): layout, atomic writer, manifest, reader, verify.

>>> from corruptkit.shards import open_dataset
>>> ds = open_dataset("out/train")               # doctest: +SKIP
>>> ds.row_groups[0], len(ds)                    # doctest: +SKIP
>>> row = ds.read_row_group(0)[0]                # doctest: +SKIP
>>> row["data"], row["mask"], row["K"], row["params"]   # doctest: +SKIP

pyarrow is imported only when a shard is read or written.
"""

from corruptkit.shards.generate import build_shard, generate
from corruptkit.shards.plan import GenerateConfig
from corruptkit.shards.reader import ShardDataset, open_dataset
from corruptkit.shards.verify import VerifyReport, verify_dataset

__all__ = ["GenerateConfig", "generate", "build_shard", "open_dataset", "ShardDataset", "verify_dataset", "VerifyReport"]
