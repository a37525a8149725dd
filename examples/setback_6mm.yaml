# Mandibular setback (the paper's Figures 8-9): the mandible moved back by 6 mm.
name: mandibular setback 6 mm
moves:
  - segment: mandible
    translate: {posterior: 6}
