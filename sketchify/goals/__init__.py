"""Goals: what a policy is asked to reach, as RT-Sketch draws them.

``augment`` is A, the randomized augmentation that turns a hindsight goal frame (and T's line
sketch of it) into the goal the policy sees -- a line sketch, a colourised sketch, Sobel edges or
the image, distorted like a person's drawing -- every draw from (seed, episode key). Relabel
uses it to make training goals and eval to make the same goal styles at test time.
"""
