(define (problem blocksworld_2)
  (:domain blocksworld)
  (:objects
    b1 b2 b3 - object)
  (:init
    (handempty)
    (ontable b3)
    (on b1 b3)
    (on b2 b1)
    (clear b2))
  (:goal (and (on b2 b1) (on b3 b2)))
)
