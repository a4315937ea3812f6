(define (problem spanner_2)
  (:domain spanner)
  (:objects
    bob - man
    shed location1 location2 location3 location4 location5 gate - location
    nut1 - nut
    spanner1 - spanner)
  (:init
    (at bob shed)
    (link shed location1)
    (link location1 location2)
    (link location2 location3)
    (link location3 location4)
    (link location4 location5)
    (link location5 gate)
    (at spanner1 location3)
    (at nut1 gate)
    (useable spanner1)
    (loose nut1))
  (:goal (and (tightened nut1)))
)
