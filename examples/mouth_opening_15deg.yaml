# Mouth opening (the paper's Figure 10): the mandible rotated 15 degrees about the
# condylar axis (a positive rotation about the axis pointing to the patient's left
# moves the chin inferior and posterior).
name: mouth opening 15 deg
moves:
  - segment: mandible
    rotate: {degrees: 15, axis: condylar, about: condyles}
