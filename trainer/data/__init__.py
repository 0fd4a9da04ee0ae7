"""The trainer's data: torch datasets over stillbox sequences, and THE numpy <-> torch edge.

- :mod:`trainer.data.pairs`: frame pairs (supervised DepthNet), the layout edge
  (``(H, W, C)`` numpy <-> ``(C, H, W)`` torch), samplers and loaders;
- :mod:`trainer.data.sequences`: N-frame windows (our datasets, real footage folders);
- :mod:`trainer.data.frames`: single frames with every ground truth the dataset has (depth,
  and flow / normals / instances when generated with ``--outputs``);
- :mod:`trainer.data.stream`: scenes rendered on the fly, a torch ``IterableDataset``;
- :mod:`trainer.data.streaming`: ``--data stream:...`` specs and the samples made of them.

The stable public names for other training code are in :mod:`trainer.datasets`.
"""
