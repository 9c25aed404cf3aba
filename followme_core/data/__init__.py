"""Data: recordings in the ``(T, N, 5)`` layout, cutting them into windows, the window cache,
and fetching the FollowMe recordings. numpy and the standard library only."""
