"""The lowest stage: errors, conventions (geometry), rotations, crops, safe file output, threads.

Nothing here imports another stage of mirefine."""
