(define (problem spanner_3)
  (:domain spanner)
  (:objects
    bob - man
    shed location1 gate - location
    nut1 - nut
    spanner1 spanner2 spanner3 - spanner)
  (:init
    (at bob shed)
    (link shed location1)
    (link location1 gate)
    (at spanner1 location1)
    (at spanner2 location1)
    (at spanner3 location1)
    (at nut1 gate)
    (useable spanner1)
    (useable spanner2)
    (useable spanner3)
    (loose nut1))
  (:goal (and (tightened nut1)))
)
