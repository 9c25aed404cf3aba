"""The named variants of FollowMe-STGCNN (``StgcnnPredictor.variants``): one
module per variant, each defining ``Network``, a ``StgcnnNetwork`` whose methods are the whole of
what sets it apart. Importing a variant imports torch."""
